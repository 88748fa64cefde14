# The service plus Prometheus scraping its /metrics. From the repository root:
#   docker compose -f docker/compose.yaml up --build
# REST on :8000, gRPC on :50051, Prometheus UI on :9090.
name: e3grasp

services:
  e3grasp:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: e3grasp:cpu
    command: ["--max-batch-size", "4", "--max-delay-ms", "5"]
    environment:
      E3GRASP_LOG_LEVEL: info
      E3GRASP_NUM_THREADS: "2"
      E3GRASP_DRAIN_TIMEOUT_S: "30"
      # E3GRASP_API_KEY: change-me   # optional: require X-API-Key / x-api-key metadata
    ports:
      - "8000:8000"
      - "50051:50051"
    # Longer than the drain: SIGTERM → not ready → in-flight work finishes → exit 0, before SIGKILL.
    stop_grace_period: 40s
    read_only: true
    tmpfs:
      - /tmp
    cap_drop: [ALL]
    security_opt:
      - no-new-privileges:true
    deploy:
      resources:
        limits:
          cpus: "2"
          memory: 2g
    restart: unless-stopped

  prometheus:
    image: prom/prometheus:v3.5.0
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.retention.time=7d
    volumes:
      - ./prometheus.yml:/etc/prometheus/prometheus.yml:ro
    ports:
      - "9090:9090"
    depends_on:
      e3grasp:
        condition: service_healthy
    restart: unless-stopped
