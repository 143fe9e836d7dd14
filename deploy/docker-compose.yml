# gpp-fleet across containers: one Zenoh router, one learner, N actors, optional console.
#
#   docker compose -f deploy/docker-compose.yml up --build
#   docker compose -f deploy/docker-compose.yml --profile console run --rm console
#   GPP_RUN=exp2 docker compose -f deploy/docker-compose.yml up      # another run name
#
# Every process is a Zenoh client of the router service (tls/router:7447); the learner does
# not embed a router here, so actors on other machines can join through the published port
# 7447 of this host. The router requires TLS and a login, and applies the fleet's ACL: make
# the secrets below first (deploy/README.md, "Secrets"). See deploy/README.md;
# tests/test_deploy.py checks this file against the real `gpp` argument parser.

name: gpp-fleet

x-gpp-image: &gpp-image
  image: gpp-fleet:latest
  build:
    context: ..
    dockerfile: deploy/Dockerfile

# What every actor service shares (the generated services below add their id and login).
x-gpp-actor: &gpp-actor
  <<: *gpp-image
  depends_on:
    - router
  init: true
  # Actors flush the transitions they hold on SIGTERM before exiting.
  stop_grace_period: 20s
  restart: on-failure

services:
  router:
    # The official zenohd image; its entrypoint passes the arguments to zenohd. Keep its
    # version in step with the eclipse-zenoh Python package (pyproject.toml pins 1.x).
    image: eclipse/zenoh:${ZENOH_VERSION:-1.10.2}
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./zenoh-router.json5:/etc/zenoh/router.json5:ro
    # Mounted at /run/secrets/<name>, where zenoh-router.json5 looks for them.
    secrets: [gpp-dictionary, gpp-tls-cert, gpp-tls-key]
    ports:
      # Published so that actors (or a console) on other hosts can connect to this one.
      - "7447:7447/tcp"
    restart: unless-stopped

  learner:
    <<: *gpp-image
    command:
      - learner
      - --run
      - ${GPP_RUN:-fleet}
      - --connect
      - tls/router:7447
      - --tls-ca
      - /run/secrets/gpp-tls-ca
      - --credentials
      - /run/secrets/gpp-learner
      - --checkpoint-dir
      - /checkpoints
      # Continue from the newest checkpoint in the volume after a restart or `up` again.
      - --resume
    volumes:
      - checkpoints:/checkpoints
    secrets: [gpp-learner, gpp-tls-ca]
    depends_on:
      - router
    # tini as PID 1 forwards SIGTERM and reaps children; the learner writes a final
    # checkpoint on SIGTERM, so give it time before Docker escalates to SIGKILL.
    init: true
    stop_grace_period: 60s
    # on-failure, not always: a learner that finished its budget exits 0 and stays down,
    # a crashed one is restarted and resumes from its checkpoint.
    restart: on-failure

  # One service per actor id, each with only its own login (actor<i>.json): Compose
  # replicas have no index, so `--scale` could only give them one shared identity. Add
  # actors with `python -m fleet_wire.access_deploy --actors N` (rewrites the block below,
  # the secrets block and the router's ACL) and `python -m fleet_wire.access deploy/secrets
  # --actor-ids 0-<N-1> --add` (their credentials); then restart the router.
  # BEGIN generated actors (python -m fleet_wire.access_deploy --actors 2; do not edit by hand)
  actor-0:
    <<: *gpp-actor
    command:
      - actor
      - --run
      - ${GPP_RUN:-fleet}
      - --id
      - "0"
      - --seed
      - "0"
      - --connect
      - tls/router:7447
      - --tls-ca
      - /run/secrets/gpp-tls-ca
      - --credentials
      - /run/secrets/gpp-actor-0
      - --batch
      - "64"
      - --spool
      - /spool
    secrets: [gpp-actor-0, gpp-tls-ca]
    volumes:
      - spool:/spool

  actor-1:
    <<: *gpp-actor
    command:
      - actor
      - --run
      - ${GPP_RUN:-fleet}
      - --id
      - "1"
      - --seed
      - "1"
      - --connect
      - tls/router:7447
      - --tls-ca
      - /run/secrets/gpp-tls-ca
      - --credentials
      - /run/secrets/gpp-actor-1
      - --batch
      - "64"
      - --spool
      - /spool
    secrets: [gpp-actor-1, gpp-tls-ca]
    volumes:
      - spool:/spool
  # END generated actors

  console:
    <<: *gpp-image
    # The operator console (issue 5); off unless asked for with --profile console.
    profiles: [console]
    command:
      - console
      - --run
      - ${GPP_RUN:-fleet}
      - --connect
      - tls/router:7447
      - --tls-ca
      - /run/secrets/gpp-tls-ca
      - --credentials
      - /run/secrets/gpp-console
    # An interactive terminal UI: `docker compose ... run --rm console` attaches to it.
    stdin_open: true
    tty: true
    secrets: [gpp-console, gpp-tls-ca]
    depends_on:
      - router

volumes:
  # Q-table checkpoints outlive the learner container (and `docker compose down`;
  # only `down -v` deletes them).
  checkpoints:
  # The actors' spools (`--spool /spool`, a folder per actor id inside): what no checkpoint
  # holds yet survives an actor's crash and is re-sent when it restarts.
  spool:

# One file per identity, made by `python -m fleet_wire.access deploy/secrets` (passwords)
# and openssl (deploy/README.md, "Secrets"); deploy/secrets/ is git-ignored. Each service
# gets only its own login. Compose mounts these files as they are on the host, so they
# must be readable by the image's user (uid 10001): `chown -R 10001 deploy/secrets`.
secrets:
  gpp-dictionary:
    file: ./secrets/access/dictionary.txt
  gpp-learner:
    file: ./secrets/access/learner.json
  # BEGIN generated actors (python -m fleet_wire.access_deploy --actors 2; do not edit by hand)
  gpp-actor-0:
    file: ./secrets/access/actor0.json
  gpp-actor-1:
    file: ./secrets/access/actor1.json
  # END generated actors
  gpp-console:
    file: ./secrets/access/console.json
  gpp-tls-ca:
    file: ./secrets/tls/ca.pem
  gpp-tls-cert:
    file: ./secrets/tls/cert.pem
  gpp-tls-key:
    file: ./secrets/tls/key.pem
