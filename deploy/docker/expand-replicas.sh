#!/bin/sh
# Usage: flare-expand-replicas FLAG NAME:PORT -- PROGRAM ARGS...
# Resolves NAME to every IPv4 address it has (a docker compose service scaled with --scale has one
# per replica), then runs PROGRAM ARGS... FLAG=ip1:PORT,ip2:PORT,... Waits up to
# FLARE_RESOLVE_TIMEOUT_S seconds (default 60) for the name to resolve. flare-orchestrator opens one
# channel per address, so each replica keeps its own simulator sessions.
set -eu
if [ "$#" -lt 4 ] || [ "$3" != "--" ]; then
  echo "usage: flare-expand-replicas FLAG NAME:PORT -- PROGRAM ARGS..." >&2
  exit 2
fi
flag=$1
target=$2
shift 3
name=${target%:*}
port=${target##*:}
if [ -z "$name" ] || [ -z "$port" ] || [ "$name" = "$target" ]; then
  echo "flare-expand-replicas: '$target' is not NAME:PORT" >&2
  exit 2
fi
deadline=$(( $(date +%s) + ${FLARE_RESOLVE_TIMEOUT_S:-60} ))
while :; do
  addrs=$(getent ahostsv4 "$name" 2>/dev/null | awk '{print $1}' | sort -u -t. -k1,1n -k2,2n -k3,3n -k4,4n | \
          sed "s/\$/:$port/" | paste -sd, -) || addrs=""
  [ -n "$addrs" ] && break
  if [ "$(date +%s)" -ge "$deadline" ]; then
    echo "flare-expand-replicas: '$name' does not resolve" >&2
    exit 1
  fi
  sleep 1
done
echo "flare-expand-replicas: $flag=$addrs" >&2
exec "$@" "$flag=$addrs"
