# Simulator workers: CPU-bound, scaled by the HorizontalPodAutoscaler. The Service is headless so that
# the orchestrator resolves every pod and keeps one channel (and its sessions) per replica.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: sim
spec:
  replicas: 4
  selector:
    matchLabels: {app.kubernetes.io/name: flare-sim}
  template:
    metadata:
      labels: {app.kubernetes.io/name: flare-sim}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9101"
        prometheus.io/path: /metrics
    spec:
      containers:
        - name: sim
          image: flare/sim
          args: ["--port=50051", "--metrics_port=9101", "--max_sessions=16",
                 "--tls_cert=/etc/flare/tls/tls.crt", "--tls_key=/etc/flare/tls/tls.key",
                 "--auth_token_file=/etc/flare/auth/token"]
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: metrics, containerPort: 9101}
          resources:
            requests: {cpu: "1", memory: 1Gi}
            limits: {cpu: "2", memory: 2Gi}
          volumeMounts:
            - {name: tls, mountPath: /etc/flare/tls, readOnly: true}
            - {name: auth, mountPath: /etc/flare/auth, readOnly: true}
          readinessProbe:
            exec:
              command: ["/usr/local/bin/flare-health", "--addr", "127.0.0.1:50051",
                        "--tls_ca", "/etc/flare/tls/ca.crt", "--tls_server_name", "flare"]
            periodSeconds: 10
          livenessProbe:
            exec:
              command: ["/usr/local/bin/flare-health", "--addr", "127.0.0.1:50051",
                        "--tls_ca", "/etc/flare/tls/ca.crt", "--tls_server_name", "flare"]
            initialDelaySeconds: 20
            periodSeconds: 20
      volumes:
        - name: tls
          secret: {secretName: flare-tls}
        - name: auth
          secret: {secretName: flare-auth}
---
apiVersion: v1
kind: Service
metadata:
  name: sim
spec:
  clusterIP: None
  selector: {app.kubernetes.io/name: flare-sim}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc}
    - {name: metrics, port: 9101, targetPort: metrics}
---
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: sim
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: sim
  minReplicas: 2
  maxReplicas: 32
  metrics:
    - type: Resource
      resource:
        name: cpu
        target: {type: Utilization, averageUtilization: 70}
