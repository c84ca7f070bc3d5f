# On top of compose.secure.yaml, on the planning workstation of a two-machine deployment: its
# router links to the robot PC's router over TLS with mutual authentication, presenting the
# workstation's link certificate (ops.link.pem, ops.link.key; its listen pair ops.pem, ops.key)
# instead of robot's, and the planning side runs
# here (recorder, trajectory, planner; the bridge and the controller run on the robot PC).
#
#   # once, anywhere: certificates naming each machine's address, then the same folder (less
#   # ca.key) copied to both machines, chowned there as in compose.secure.yaml
#   bin/clarke certs --out docker/secrets --host robot=192.168.10.2 --host ops=192.168.10.3
#
#   # robot PC (192.168.10.2)
#   CLARKE_LINK_LISTEN=tls/192.168.10.2:7448 \
#       docker compose -f docker/compose.secure.yaml up -d router bridge controller
#
#   # workstation (192.168.10.3)
#   CLARKE_ZENOH_ROUTER_CONNECT=tls/192.168.10.2:7448 \
#       docker compose -f docker/compose.secure.yaml -f docker/compose.secure-ops.yaml \
#       up -d router recorder trajectory planner
#
# Both routers load the same users' dictionary and trust each other by the common names of
# their certificates (CLARKE_SECURITY_ROUTERS, default robot,ops): the robot PC's router trusts
# the workstation's link certificate together with the router user's password, the workstation's
# router the robot PC's listen certificate it dialled. Every service stays a client
# of its own machine's router on loopback; only the routers' link crosses the network, so open
# TCP port 7448 on the robot PC to the workstation only.

services:
  router:
    environment:
      CLARKE_ZENOH_ROUTER_CONNECT: ${CLARKE_ZENOH_ROUTER_CONNECT:?the robot PC router's TLS endpoint, e.g. tls/192.168.10.2:7448}

secrets:
  host_cert: {file: "${CLARKE_SECRETS_DIR:-./secrets}/ops.pem"}
  host_key: {file: "${CLARKE_SECRETS_DIR:-./secrets}/ops.key"}
  link_cert: {file: "${CLARKE_SECRETS_DIR:-./secrets}/ops.link.pem"}
  link_key: {file: "${CLARKE_SECRETS_DIR:-./secrets}/ops.link.key"}
