# nginx as the load balancer of docker/compose.scale.yaml: REST (HTTP/1.1) and gRPC (HTTP/2) spread over
# every e3grasp replica. Built on the same BASE_IMAGE argument as the service image (`make image`
# passes its locally bootstrapped Debian base; users get Debian's slim image).
#
#   docker build -t e3grasp-lb:nginx docker/lb
ARG BASE_IMAGE=debian:bookworm-slim
FROM ${BASE_IMAGE}
# Debian's nginx at the suite's current (security-updated) version: pinning an exact one breaks the build
# on the next stable update.
# hadolint ignore=DL3008
RUN apt-get update && \
    apt-get install -y --no-install-recommends nginx && \
    rm -rf /var/lib/apt/lists/* /etc/nginx/sites-enabled/* && \
    ln -sf /dev/stdout /var/log/nginx/access.log && ln -sf /dev/stderr /var/log/nginx/error.log
COPY nginx.conf /etc/nginx/nginx.conf
EXPOSE 8080 50051
STOPSIGNAL SIGQUIT
CMD ["nginx", "-g", "daemon off;"]
