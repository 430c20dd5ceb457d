#!/bin/bash
# The two Secrets the manifests reference (docs/deployment.md, Security):
#   flare-tls   ca.crt, tls.crt, tls.key: a farm CA and one certificate signed by it, for the name
#               "flare" (every client checks that name: --tls_server_name=flare), the Service names,
#               localhost and 127.0.0.1 (probes, port-forwards); usable as server and client certificate
#   flare-auth  token: the bearer token every RPC but health must carry
# Usage: deploy/k8s/make-secrets.sh [--out DIR] [--no-apply] [--days N]
#   Writes the files to DIR (default: a new temporary directory; it holds the CA key: keep it or
#   delete it), then creates or updates the Secrets in namespace flare with kubectl, unless --no-apply.
set -euo pipefail

OUT="" APPLY=1 DAYS=365 NS=flare
while [ $# -gt 0 ]; do
  case "$1" in
    --out) OUT="$2"; shift 2 ;;
    --no-apply) APPLY=0; shift ;;
    --days) DAYS="$2"; shift 2 ;;
    *) echo "make-secrets.sh: unknown argument '$1'" >&2; exit 2 ;;
  esac
done
[ -n "$OUT" ] || OUT=$(mktemp -d -t flare-secrets.XXXXXX)
mkdir -p "$OUT"
umask 077

SANS="DNS:flare,DNS:sim,DNS:policy,DNS:arbiter,DNS:orchestrator"
for s in sim policy arbiter orchestrator; do SANS="$SANS,DNS:$s.$NS.svc,DNS:$s.$NS.svc.cluster.local"; done
SANS="$SANS,DNS:localhost,IP:127.0.0.1"

openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days "$DAYS" \
  -subj "/CN=flare farm CA" -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
  -keyout "$OUT/ca.key" -out "$OUT/ca.crt" 2>/dev/null
openssl req -new -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -subj "/CN=flare" \
  -keyout "$OUT/tls.key" -out "$OUT/tls.csr" 2>/dev/null
printf 'subjectAltName=%s\nbasicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n' \
  "$SANS" > "$OUT/tls.ext"
openssl x509 -req -in "$OUT/tls.csr" -CA "$OUT/ca.crt" -CAkey "$OUT/ca.key" -CAcreateserial -days "$DAYS" \
  -extfile "$OUT/tls.ext" -out "$OUT/tls.crt" 2>/dev/null
rm -f "$OUT/tls.csr" "$OUT/tls.ext" "$OUT/ca.srl"
openssl rand -hex 32 > "$OUT/token"
echo "make-secrets.sh: wrote ca.crt, ca.key, tls.crt, tls.key, token to $OUT"

if [ "$APPLY" = 1 ]; then
  kubectl get namespace "$NS" >/dev/null 2>&1 || kubectl create namespace "$NS"
  kubectl -n "$NS" create secret generic flare-tls --from-file=ca.crt="$OUT/ca.crt" \
    --from-file=tls.crt="$OUT/tls.crt" --from-file=tls.key="$OUT/tls.key" --dry-run=client -o yaml | kubectl apply -f -
  kubectl -n "$NS" create secret generic flare-auth --from-file=token="$OUT/token" --dry-run=client -o yaml \
    | kubectl apply -f -
  echo "make-secrets.sh: Secrets flare-tls and flare-auth applied in namespace $NS"
fi
