# One image for every gpp role: learner, actor, console (and `gpp up` on a single host).
# The Zenoh router in deploy/ runs from the official eclipse/zenoh image instead.
#
#   docker build -f deploy/Dockerfile -t gpp-fleet:latest .     # from the repository root
#   docker run --rm gpp-fleet:latest learner --help
#
# Built from the repository root as context (docker-compose.yml sets context: ..).

FROM python:3.11-slim

# Unbuffered output so that `docker compose logs` shows progress lines as they happen;
# no .pyc files or pip cache in the image.
ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /src

# Copy only what the package build needs (not runs/, docs/ or tests/), dependencies
# declaration first so that a code-only change reuses the layer cache where it can.
COPY pyproject.toml README.md ./
COPY cli ./cli
COPY gpp ./gpp
COPY actors ./actors
COPY learner_service ./learner_service
COPY fleet ./fleet
COPY fleet_wire ./fleet_wire
COPY operator_console ./operator_console
COPY cli ./cli
RUN pip install . && rm -rf /src/build

# Run as an unprivileged user. /checkpoints and /spool (the actors' --spool) exist in the
# image and belong to that user, so a fresh named Docker volume mounted there inherits the
# ownership and is writable
# (Kubernetes gets the same through fsGroup in the learner StatefulSet).
RUN useradd --create-home --uid 10001 gpp && mkdir -p /checkpoints /spool && chown gpp:gpp /checkpoints /spool
USER gpp
WORKDIR /home/gpp

# Zenoh's default port: only listened on when the container runs a learner with
# --listen (its embedded router); actors and the console only connect out.
EXPOSE 7447/tcp

ENTRYPOINT ["gpp"]
CMD ["--help"]
