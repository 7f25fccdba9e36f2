# Load every dashboard JSON in the folder that compose mounts from docker/grafana/dashboards.
apiVersion: 1
providers:
  - name: coma-dist
    folder: ""
    type: file
    disableDeletion: true
    allowUiUpdates: false
    options:
      path: /etc/grafana/dashboards
