# The policy server on accelerator nodes (nodes labelled flare.dev/accelerator=true, with the NVIDIA
# device plugin's nvidia.com/gpu resource and the usual GPU taint).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: policy
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: flare-policy}
  template:
    metadata:
      labels: {app.kubernetes.io/name: flare-policy}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9102"
        prometheus.io/path: /metrics
    spec:
      nodeSelector: {flare.dev/accelerator: "true"}
      tolerations:
        - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
      containers:
        - name: policy
          image: flare/policy
          args: ["--port=50052", "--metrics_port=9102", "--model=/models/vla_lowdim", "--threads=4",
                 "--tls_cert=/etc/flare/tls/tls.crt", "--tls_key=/etc/flare/tls/tls.key",
                 "--auth_token_file=/etc/flare/auth/token"]
          ports:
            - {name: grpc, containerPort: 50052}
            - {name: metrics, containerPort: 9102}
          resources:
            requests: {cpu: "2", memory: 4Gi}
            limits: {cpu: "4", memory: 8Gi, nvidia.com/gpu: "1"}
          volumeMounts:
            - {name: tls, mountPath: /etc/flare/tls, readOnly: true}
            - {name: auth, mountPath: /etc/flare/auth, readOnly: true}
            - {name: models, mountPath: /models, readOnly: true}
          readinessProbe:
            exec:
              command: ["/usr/local/bin/flare-health", "--addr", "127.0.0.1:50052",
                        "--tls_ca", "/etc/flare/tls/ca.crt", "--tls_server_name", "flare"]
            periodSeconds: 10
          livenessProbe:
            exec:
              command: ["/usr/local/bin/flare-health", "--addr", "127.0.0.1:50052",
                        "--tls_ca", "/etc/flare/tls/ca.crt", "--tls_server_name", "flare"]
            initialDelaySeconds: 60
            periodSeconds: 20
      volumes:
        - name: tls
          secret: {secretName: flare-tls}
        - name: auth
          secret: {secretName: flare-auth}
        - name: models
          persistentVolumeClaim: {claimName: flare-models, readOnly: true}
---
apiVersion: v1
kind: Service
metadata:
  name: policy
spec:
  selector: {app.kubernetes.io/name: flare-policy}
  ports:
    - {name: grpc, port: 50052, targetPort: grpc}
    - {name: metrics, port: 9102, targetPort: metrics}
