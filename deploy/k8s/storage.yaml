# Models (read by every policy replica: ReadOnlyMany) and results (the orchestrator's SQLite and reports).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: flare-models
spec:
  accessModes: [ReadOnlyMany]
  resources:
    requests:
      storage: 10Gi
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: flare-results
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests:
      storage: 20Gi
