# Scrape jobs for a Prometheus in (or reaching) the Kubernetes cluster of docker/k8s/: add them to its
# scrape_configs (and docker/alerts.yml to its rule_files). They keep the coma-dist pods that carry the
# prometheus.io annotations and name the jobs coma-learner and coma-worker from the pods'
# app.kubernetes.io/component label, the job names the alert rules match. The generic `kubernetes-pods` job
# of many Prometheus setups scrapes the same pods under job="kubernetes-pods": then ComaLearnerAbsent fires
# while the learner is up and ComaLearnerDown never fires, so drop coma-dist's pods from that job (its keep
# rule on the annotation plus a drop on app_kubernetes_io_name="coma-dist") when you add these.
scrape_configs:
  - job_name: coma-k8s
    kubernetes_sd_configs:
      - role: pod
        namespaces:
          names: [coma]
    relabel_configs:
      - source_labels: [__meta_kubernetes_pod_label_app_kubernetes_io_name]
        regex: coma-dist
        action: keep
      - source_labels: [__meta_kubernetes_pod_annotation_prometheus_io_scrape]
        regex: "true"
        action: keep
      - source_labels: [__meta_kubernetes_pod_label_app_kubernetes_io_component]
        regex: (learner|worker)
        action: keep
      # job = coma-learner / coma-worker (docker/alerts.yml), whatever this scrape config is called
      - source_labels: [__meta_kubernetes_pod_label_app_kubernetes_io_component]
        target_label: job
        replacement: coma-$1
      - source_labels: [__address__, __meta_kubernetes_pod_annotation_prometheus_io_port]
        regex: ([^:]+)(?::\d+)?;(\d+)
        target_label: __address__
        replacement: $1:$2
      - source_labels: [__meta_kubernetes_pod_annotation_prometheus_io_path]
        regex: (.+)
        target_label: __metrics_path__
      - source_labels: [__meta_kubernetes_pod_name]
        target_label: instance
