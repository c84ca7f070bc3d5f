# compose.yaml under the security profile (docs/security.md): the same six services on one host,
# each a Zenoh client of the router that authenticates it (user and password of its role) and
# checks every message against the generated access control, deny by default.
#
# 1. Make the secrets once (a CA, host certificates, a password per role), outside the image:
#
#      bin/clarke certs --out docker/secrets          # or any folder: CLARKE_SECRETS_DIR=/abs/path
#
#    Keep that folder out of git and move ca.key off the machine afterwards.
#
# 2. Hand the files the containers read to their user. They are mounted as compose secrets, and
#    Compose (without Swarm) bind-mounts a file secret as it is: the owner and mode of the host
#    file (0600) are what the container sees, and the `uid`, `gid` and `mode` of a secret are
#    ignored. The services run as uid 10001 and refuse a credentials or key file that group or
#    others may read, so chown (not chmod) these to 10001; operator.cred and viewer.cred stay
#    yours, for the tools on the host:
#
#      cd docker/secrets && sudo chown 10001:10001 robot.key robot.link.key ops.key ops.link.key \
#          users/dictionary.txt users/router.cred users/recorder.cred users/bridge.cred \
#          users/controller.cred users/trajectory.cred users/planner.cred
#
# 3. Run, and use it from the host as the operator (every role may list the live services):
#
#      docker compose -f docker/compose.secure.yaml up -d
#      export CLARKE_SECURITY=on CLARKE_SECURITY_CREDENTIALS_FILE=docker/secrets/users/operator.cred
#      bin/clarke status
#      bin/clarke goto --bend 0 1.0 0.5 --bend 1 0.6 2.0
#      docker compose -f docker/compose.secure.yaml down
#
# Each service is given only its own .cred file and no certificate or key: it reaches the router on
# loopback with its password. The router also gets the users' dictionary, the CA and this host's
# router certificates: the listen pair (robot.pem: its TLS listener for another router, below)
# and the link pair (robot.link.pem: what it presents dialling another router). No other container
# holds a router's key (docs/security.md, "Which files each process gets"). Host networking,
# loopback endpoints, multicast scouting off, as in compose.yaml; the health check
# (`clarke health`) runs with the service's own credentials.
#
# Two machines: on the robot PC, the router also listens for the workstation's router over TLS
# with mutual authentication (robot.pem must name the address: `clarke certs --host
# robot=192.168.10.2 --host ops=192.168.10.3`), and only the robot's services run there:
#
#      CLARKE_LINK_LISTEN=tls/192.168.10.2:7448 \
#          docker compose -f docker/compose.secure.yaml up -d router bridge controller
#
# and the workstation runs compose.secure-ops.yaml on top of this file (see there).

x-clarke: &clarke
  image: ${CLARKE_IMAGE:-clarke-framework:latest}
  network_mode: host
  restart: unless-stopped
  stop_grace_period: 5s
  environment: &env
    CLARKE_ZENOH_CONNECT: tcp/127.0.0.1:${CLARKE_ZENOH_PORT:-7447}
    CLARKE_LOG_LEVEL: ${CLARKE_LOG_LEVEL:-INFO}
    CLARKE_STATS_PERIOD_S: ${CLARKE_STATS_PERIOD_S:-1.0}
    CLARKE_SECURITY: "on"
  healthcheck:
    test: ["CMD", "/opt/clarke/bin/clarke", "health"]
    interval: 10s
    timeout: 8s
    start_period: 20s
    retries: 3

services:
  router:
    <<: *clarke
    command: ["run", "router"]
    environment:
      <<: *env
      # Loopback for this host's services; with CLARKE_LINK_LISTEN also the link for another
      # router (an empty entry of the list is dropped).
      CLARKE_ZENOH_LISTEN: tcp/127.0.0.1:${CLARKE_ZENOH_PORT:-7447},${CLARKE_LINK_LISTEN:-}
      CLARKE_SECURITY_CREDENTIALS_FILE: /run/secrets/router_cred
      CLARKE_SECURITY_DICTIONARY_FILE: /run/secrets/dictionary
      CLARKE_SECURITY_CA_FILE: /run/secrets/ca
      CLARKE_SECURITY_CERT_FILE: /run/secrets/host_cert
      CLARKE_SECURITY_KEY_FILE: /run/secrets/host_key
      CLARKE_SECURITY_LINK_CERT_FILE: /run/secrets/link_cert
      CLARKE_SECURITY_LINK_KEY_FILE: /run/secrets/link_key
      CLARKE_SECURITY_ROUTERS: ${CLARKE_SECURITY_ROUTERS:-robot,ops}
    secrets: [router_cred, dictionary, ca, host_cert, host_key, link_cert, link_key]

  recorder:
    <<: *clarke
    command: ["run", "recorder"]
    environment:
      <<: *env
      CLARKE_RECORDER_PATH: /data/recording.mcap
      CLARKE_SECURITY_CREDENTIALS_FILE: /run/secrets/recorder_cred
    secrets: [recorder_cred]
    volumes:
      - recordings:/data
    depends_on: [router]

  bridge:
    <<: *clarke
    command: ["run", "bridge"]
    environment:
      <<: *env
      CLARKE_BUS_LOG: /data/bus.log
      CLARKE_CAN_INTERFACE: virtual
      CLARKE_SECURITY_CREDENTIALS_FILE: /run/secrets/bridge_cred
    secrets: [bridge_cred]
    volumes:
      - recordings:/data
    depends_on: [router]

  controller:
    <<: *clarke
    command: ["run", "controller"]
    environment:
      <<: *env
      CLARKE_SECURITY_CREDENTIALS_FILE: /run/secrets/controller_cred
    secrets: [controller_cred]
    depends_on: [router]

  trajectory:
    <<: *clarke
    command: ["run", "trajectory"]
    environment:
      <<: *env
      CLARKE_SECURITY_CREDENTIALS_FILE: /run/secrets/trajectory_cred
    secrets: [trajectory_cred]
    depends_on: [router]

  planner:
    <<: *clarke
    command: ["run", "planner"]
    environment:
      <<: *env
      CLARKE_PLANNER_SOURCE: ${CLARKE_PLANNER_SOURCE:-command}
      CLARKE_SECURITY_CREDENTIALS_FILE: /run/secrets/planner_cred
    secrets: [planner_cred]
    depends_on: [router]

secrets:
  dictionary: {file: "${CLARKE_SECRETS_DIR:-./secrets}/users/dictionary.txt"}
  router_cred: {file: "${CLARKE_SECRETS_DIR:-./secrets}/users/router.cred"}
  recorder_cred: {file: "${CLARKE_SECRETS_DIR:-./secrets}/users/recorder.cred"}
  bridge_cred: {file: "${CLARKE_SECRETS_DIR:-./secrets}/users/bridge.cred"}
  controller_cred: {file: "${CLARKE_SECRETS_DIR:-./secrets}/users/controller.cred"}
  trajectory_cred: {file: "${CLARKE_SECRETS_DIR:-./secrets}/users/trajectory.cred"}
  planner_cred: {file: "${CLARKE_SECRETS_DIR:-./secrets}/users/planner.cred"}
  ca: {file: "${CLARKE_SECRETS_DIR:-./secrets}/ca.pem"}
  host_cert: {file: "${CLARKE_SECRETS_DIR:-./secrets}/robot.pem"}
  host_key: {file: "${CLARKE_SECRETS_DIR:-./secrets}/robot.key"}
  link_cert: {file: "${CLARKE_SECRETS_DIR:-./secrets}/robot.link.pem"}
  link_key: {file: "${CLARKE_SECRETS_DIR:-./secrets}/robot.link.key"}

volumes:
  recordings:
