# The orchestrator serves evaluations (and their metrics); the evaluation Job submits one to it.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: orchestrator
spec:
  replicas: 1
  strategy: {type: Recreate}  # one writer of results.sqlite
  selector:
    matchLabels: {app.kubernetes.io/name: flare-orchestrator}
  template:
    metadata:
      labels: {app.kubernetes.io/name: flare-orchestrator}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9104"
        prometheus.io/path: /metrics
    spec:
      containers:
        - name: orchestrator
          image: flare/orchestrator
          command: ["/usr/local/bin/flare-expand-replicas", "--sim", "sim:50051", "--",
                    "/usr/local/bin/flare-orchestrator"]
          args: ["--port=50054", "--metrics_port=9104", "--policy=policy:50052", "--arbiter=arbiter:50053",
                 "--out_dir=/results", "--tls_cert=/etc/flare/tls/tls.crt", "--tls_key=/etc/flare/tls/tls.key",
                 "--auth_token_file=/etc/flare/auth/token",
                 "--tls_ca=/etc/flare/tls/ca.crt", "--tls_server_name=flare"]
          ports:
            - {name: grpc, containerPort: 50054}
            - {name: metrics, containerPort: 9104}
          resources:
            requests: {cpu: "1", memory: 1Gi}
            limits: {cpu: "2", memory: 4Gi}
          volumeMounts:
            - {name: tls, mountPath: /etc/flare/tls, readOnly: true}
            - {name: auth, mountPath: /etc/flare/auth, readOnly: true}
            - {name: results, mountPath: /results}
          readinessProbe:
            exec:
              command: ["/usr/local/bin/flare-health", "--addr", "127.0.0.1:50054",
                        "--tls_ca", "/etc/flare/tls/ca.crt", "--tls_server_name", "flare"]
            periodSeconds: 10
      volumes:
        - name: tls
          secret: {secretName: flare-tls}
        - name: auth
          secret: {secretName: flare-auth}
        - name: results
          persistentVolumeClaim: {claimName: flare-results}
---
apiVersion: v1
kind: Service
metadata:
  name: orchestrator
spec:
  selector: {app.kubernetes.io/name: flare-orchestrator}
  ports:
    - {name: grpc, port: 50054, targetPort: grpc}
    - {name: metrics, port: 9104, targetPort: metrics}
