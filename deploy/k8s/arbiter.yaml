# The arbiter: the oracle by default. For an MLLM backend, create the flare-arbiter-keys Secret
# (OPENAI_API_KEY and/or GEMINI_API_KEY) and change --backends/--default_backend below.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: arbiter
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: flare-arbiter}
  template:
    metadata:
      labels: {app.kubernetes.io/name: flare-arbiter}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9103"
        prometheus.io/path: /metrics
    spec:
      containers:
        - name: arbiter
          image: flare/arbiter
          args: ["--port=50053", "--metrics_port=9103", "--backends=oracle", "--default_backend=oracle",
                 "--tls_cert=/etc/flare/tls/tls.crt", "--tls_key=/etc/flare/tls/tls.key",
                 "--auth_token_file=/etc/flare/auth/token"]
          ports:
            - {name: grpc, containerPort: 50053}
            - {name: metrics, containerPort: 9103}
          envFrom:
            - secretRef: {name: flare-arbiter-keys, optional: true}
          resources:
            requests: {cpu: 500m, memory: 512Mi}
            limits: {cpu: "2", memory: 2Gi}
          volumeMounts:
            - {name: tls, mountPath: /etc/flare/tls, readOnly: true}
            - {name: auth, mountPath: /etc/flare/auth, readOnly: true}
          readinessProbe:
            exec:
              command: ["/usr/local/bin/flare-health", "--addr", "127.0.0.1:50053",
                        "--tls_ca", "/etc/flare/tls/ca.crt", "--tls_server_name", "flare"]
            periodSeconds: 10
      volumes:
        - name: tls
          secret: {secretName: flare-tls}
        - name: auth
          secret: {secretName: flare-auth}
---
apiVersion: v1
kind: Service
metadata:
  name: arbiter
spec:
  selector: {app.kubernetes.io/name: flare-arbiter}
  ports:
    - {name: grpc, port: 50053, targetPort: grpc}
    - {name: metrics, port: 9103, targetPort: metrics}
