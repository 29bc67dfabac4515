apiVersion: 1
providers:
  - name: lalb
    folder: lalb
    type: file
    options:
      path: /var/lib/grafana/dashboards
