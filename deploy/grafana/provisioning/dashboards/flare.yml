apiVersion: 1
providers:
  - name: flare
    folder: flare
    type: file
    disableDeletion: true
    allowUiUpdates: false
    options:
      path: /var/lib/grafana/dashboards
