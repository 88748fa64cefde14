# Scale-out on one host: N replicas of the CPU image behind nginx (docker/lb), which spreads REST
# (HTTP/1.1) and gRPC (HTTP/2) over them. From the repository root, after `make image`:
#   docker compose -f docker/compose.scale.yaml -p e3grasp-scale up -d --scale e3grasp=2
#   (docker-compose v1: the same arguments)
# REST on 127.0.0.1:8000, gRPC on 127.0.0.1:50051 (E3GRASP_LB_HTTP_PORT / E3GRASP_LB_GRPC_PORT).
# nginx reads the replicas' addresses at start-up: after `--scale e3grasp=N`, restart lb.
# tests/deploy/test_image_scale.py runs this file (`make test-image`); Kubernetes is the scale-out engine
# for real fleets (docker/k8s/, docker/README.md).
version: "3.8"

services:
  e3grasp:
    image: ${E3GRASP_IMAGE:-e3grasp:cpu}
    build:
      context: ..
      dockerfile: docker/Dockerfile
    command: ["--max-batch-size", "4", "--max-delay-ms", "5"]
    environment:
      E3GRASP_NUM_THREADS: "${E3GRASP_NUM_THREADS:-2}"
      E3GRASP_DRAIN_TIMEOUT_S: "30"
    expose: ["8000", "50051"]
    stop_grace_period: 40s
    # the image's HEALTHCHECK command, checked every 5 s (not 15): the LB starts sooner after a scale-up
    healthcheck:
      interval: 5s
      start_period: 90s
    read_only: true
    tmpfs:
      - /tmp
    cap_drop: [ALL]
    security_opt:
      - no-new-privileges:true

  lb:
    image: ${E3GRASP_LB_IMAGE:-e3grasp-lb:nginx}
    build:
      context: lb
    ports:
      - "127.0.0.1:${E3GRASP_LB_HTTP_PORT:-8000}:8080"
      - "127.0.0.1:${E3GRASP_LB_GRPC_PORT:-50051}:50051"
    depends_on:
      e3grasp:
        condition: service_healthy
