# Prometheus scrape config for docker/compose.yaml: the e3grasp service's /metrics on its REST port.
global:
  scrape_interval: 5s
  evaluation_interval: 15s

scrape_configs:
  - job_name: e3grasp
    metrics_path: /metrics
    static_configs:
      - targets: ["e3grasp:8000"]
        labels:
          service: e3grasp
