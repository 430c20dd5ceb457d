# One evaluation as a Job: submits it to the orchestrator and follows it to the end. A restarted pod
# resumes the same evaluation id (finished episodes are not run again).
# Another run: change metadata.name and --id (or use `kubectl create job --from=...`).
apiVersion: batch/v1
kind: Job
metadata:
  name: evaluation
spec:
  backoffLimit: 6
  template:
    metadata:
      labels: {app.kubernetes.io/name: flare-evaluation}
    spec:
      restartPolicy: OnFailure
      containers:
        - name: evaluation
          image: flare/client
          args: ["eval", "--orchestrator", "orchestrator:50054", "--id", "k8s-nightly", "--tasks", "coffee_d0",
                 "--methods", "retry,oracle", "--trials", "50",
                 "--tls_ca", "/etc/flare/tls/ca.crt", "--tls_server_name", "flare",
                 "--auth_token_file", "/etc/flare/auth/token"]
          resources:
            requests: {cpu: 100m, memory: 128Mi}
          volumeMounts:
            - {name: tls, mountPath: /etc/flare/tls, readOnly: true}
            - {name: auth, mountPath: /etc/flare/auth, readOnly: true}
      volumes:
        - name: tls  # the CA alone: the client needs no key
          secret:
            secretName: flare-tls
            items: [{key: ca.crt, path: ca.crt}]
        - name: auth
          secret: {secretName: flare-auth}
