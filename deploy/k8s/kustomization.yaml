# A multi-node flare farm: `kubectl apply -k deploy/k8s` (see docs/deployment.md). Point the images at
# your registry with `kustomize edit set image flare/sim=REGISTRY/flare/sim:TAG` (and the others).
# Every service serves TLS and checks a bearer token: create the Secrets flare-tls (ca.crt, tls.crt,
# tls.key) and flare-auth (token) first, e.g. with deploy/k8s/make-secrets.sh.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: flare
labels:
  - pairs:
      app.kubernetes.io/part-of: flare
resources:
  - namespace.yaml
  - storage.yaml
  - sim.yaml
  - policy.yaml
  - arbiter.yaml
  - orchestrator.yaml
  - evaluation-job.yaml
images:
  - name: flare/sim
    newTag: dev
  - name: flare/policy
    newTag: dev
  - name: flare/arbiter
    newTag: dev
  - name: flare/orchestrator
    newTag: dev
  - name: flare/client
    newTag: dev
