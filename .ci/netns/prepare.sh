#!/usr/bin/env bash
# Prepare this machine for the multi-host tests (hosts as network namespaces, testbed/hosts.py):
# iproute2 (ip netns, ss) and nftables (per-packet loss and partitions between hosts).
# Idempotent; as root. The kernel needs network namespaces, veth, a bridge and nf_tables
# (Debian's has them; this one has no netem, which is why loss is made with nftables and
# delay with testbed/delay_proxy.py).
set -euo pipefail
export DEBIAN_FRONTEND=noninteractive
missing=()
command -v ip >/dev/null || missing+=(iproute2)
command -v ss >/dev/null || missing+=(iproute2)
command -v nft >/dev/null || missing+=(nftables)
command -v setpriv >/dev/null || missing+=(util-linux)
if [ ${#missing[@]} -gt 0 ]; then
    echo "== netns: apt-get install ${missing[*]}"
    apt-get update -qq >/dev/null
    apt-get install -y -qq "${missing[@]}" >/dev/null
fi
ip netns list >/dev/null
nft --version
