# The clarke-framework image: the `clarke` command and its networked services over Zenoh.
#
# Build: the build installs only wheels from build/wheels (no network), so make them first with
# a Python 3.11 (the base image's python3 is 3.11, so cp311 wheels fit), from the project root:
#
#   python3.11 -m pip wheel --wheel-dir build/wheels .
#   docker build -f docker/Dockerfile -t clarke-framework .       # FROM python:3.11-slim
#
# CI has no image registry and builds FROM a local debootstrap image instead:
#   .ci/docker/build.sh     (= .ci/docker/prepare.sh, then
#                            docker build --build-arg BASE_IMAGE=clarke-base:bookworm ...)
# prepare.sh makes clarke-base:bookworm once (debootstrap --variant=minbase bookworm with
# python3, python3-venv and python3-pip, then docker import) and the wheels. The build context
# is the project root; /.dockerignore lets only build/wheels through.
#
# What the image holds: the services and their dependencies (pyproject.toml's dependencies),
# no optional extra: no matplotlib (figures: `clarke plot`, `simulate`, `demo` say which extra
# they need and exit 2) and no foxglove-sdk (viewer). For an image with the figures:
#   python3.11 -m pip wheel --wheel-dir build/wheels '.[figures]'     (or CLARKE_WHEEL_EXTRAS=figures
#   docker build --build-arg EXTRAS=figures ...                         .ci/docker/prepare.sh)
#
# Size (docker image inspect; `.ci/docker/build.sh` prints it), on clarke-base:bookworm (190.8 MB):
#   before (matplotlib a dependency, FROM the base plus the venv with pip)    457.8 MB (479.2 MB
#                                                                            with today's wheels)
#   now (no extra, pruned as below, one layer, wheels stripped by prepare.sh) 215.5 MB
#   (docs/deployment.md has the breakdown; wheels made by hand are not stripped: ~30 MB more)
# How: the venv loses pip, setuptools, test suites, type stubs and zstandard's second (cffi)
# backend; the base's root file system loses what nothing at run time reads (documentation,
# manual pages, translations, apt lists and caches, pip/setuptools/wheel, ensurepip, idlelib,
# lib2to3, pydoc_data, Python headers, glibc's gconv modules: iconv charsets beyond the built-in
# UTF-8/ASCII/Latin-1, which Python's codecs never use), and the final image is that tree copied
# FROM scratch as one layer. No pip in the image: it installs nothing at run time (rebuild to
# change it).
#
# Run, with host networking and loopback endpoints (no container network is needed):
#
#   docker run --rm --network host clarke-framework run router
#   docker run --rm --network host clarke-framework run planner
#   docker run --rm --network host -v "$PWD/out:/data" clarke-framework dbc --out /data/robot.dbc
#
# Settings are CLARKE_<NAME> environment variables (see common/config.py), for example
#   CLARKE_ZENOH_CONNECT   Zenoh endpoints to connect to (default below: the router on loopback)
#   CLARKE_ROBOT_FILE      robot file; to use your own, mount it and point at it:
#       -v "$PWD/robot.toml:/config/robot.toml:ro" -e CLARKE_ROBOT_FILE=/config/robot.toml
#     Without it the shipped paper robot is used (the variable is left unset here on purpose,
#     as a path that is not mounted would be an error).
#
# The container runs as the user clarke (uid 10001, gid 10001); its working folder is the
# volume /data (recordings, figures). A host folder mounted there must be writable by uid
# 10001, or run with --user "$(id -u):$(id -g)".

ARG BASE_IMAGE=python:3.11-slim

# ---- build: a virtual environment with the project and its dependencies, from wheels only ----
FROM ${BASE_IMAGE} AS build
# Marks this stage's (untagged) images, so that .ci/docker/build.sh can prune old ones.
LABEL org.clarke-framework.stage=build
# Optional extras to install too (comma-separated, e.g. figures); their wheels must be in
# build/wheels. Default none: the services only.
ARG EXTRAS=""
COPY build/wheels /wheels
RUN set -eu \
 && python3 -m venv /opt/clarke \
 && /opt/clarke/bin/python -m pip install --no-index --find-links /wheels --no-cache-dir \
        --disable-pip-version-check "clarke-framework${EXTRAS:+[$EXTRAS]}" \
 && /opt/clarke/bin/python -m pip uninstall --yes --quiet --disable-pip-version-check pip setuptools \
 && sp=/opt/clarke/lib/python3.11/site-packages \
 && rm -rf "$sp"/_distutils_hack "$sp"/distutils-precedence.pth "$sp"/pkg_resources \
 && find "$sp" -depth -type d -name tests -path "$sp/numpy/*" -exec rm -rf {} + \
 && find "$sp" -name '*.pyi' -delete \
 && rm -f "$sp"/zstandard/_cffi.*.so "$sp"/zstandard/backend_cffi.py \
 && /opt/clarke/bin/python -c "import numpy, zenoh, zstandard, lz4.frame, msgpack, can, cantools, canopen, \
        mcap.writer, mcap.reader, cryptography.x509, common.kinematics, services.runtime, robot_bridge.bridge, \
        robot_bridge.clarke_can.bridge, robot_bridge.canopen402.bridge, simulators.drive_sim_service, \
        orchestration.embedded, recordings.recording, certificates.certs" \
 && /opt/clarke/bin/clarke --help >/dev/null

# ---- root: the base without what nothing at run time reads, plus the venv and the user ----
FROM ${BASE_IMAGE} AS root
LABEL org.clarke-framework.stage=build
COPY --from=build /opt/clarke /opt/clarke
RUN set -eu \
 && find /usr/share/doc -mindepth 1 ! -type d ! -name copyright -delete \
 && rm -rf /usr/share/man/* /usr/share/info/* /usr/share/lintian /usr/share/linda \
 && find /usr/share/locale -mindepth 1 -maxdepth 1 -type d -exec rm -rf {} + \
 && rm -rf /var/lib/apt/lists/* /var/cache/apt/* /var/cache/debconf/*-old /var/log/* \
 && for sp in /usr/lib/python3/dist-packages /usr/local/lib/python3.11/site-packages; do \
        rm -rf "$sp"/pip "$sp"/pip-* "$sp"/setuptools "$sp"/setuptools-* "$sp"/pkg_resources \
               "$sp"/_distutils_hack "$sp"/distutils-precedence.pth "$sp"/wheel "$sp"/wheel-*; \
    done \
 && rm -rf /usr/share/python-wheels /usr/bin/pip /usr/bin/pip3* /usr/local/bin/pip* \
 && for lib in /usr/lib/python3.11 /usr/local/lib/python3.11; do \
        rm -rf "$lib"/ensurepip "$lib"/idlelib "$lib"/lib2to3 "$lib"/pydoc_data "$lib"/turtledemo "$lib"/tkinter; \
    done \
 && rm -rf /usr/include/python3.11 /usr/local/include/python3.11 \
 && rm -rf /usr/lib/x86_64-linux-gnu/gconv \
 && useradd --uid 10001 --user-group --create-home --home-dir /home/clarke --shell /bin/sh clarke \
 && mkdir -p /data /config \
 && chown clarke:clarke /data \
 && /opt/clarke/bin/clarke --help >/dev/null

# ---- final: that tree as one layer (files deleted above take no room, as they would in a layer
# on top of the base) ----
FROM scratch
COPY --from=root / /
LABEL org.opencontainers.image.title="clarke-framework" \
      org.opencontainers.image.description="Real-time motion control for displacement-actuated continuum robots on Clarke coordinates, over Eclipse Zenoh" \
      org.opencontainers.image.licenses="Apache-2.0"

# PATH is spelled out: nothing of the base's environment comes along FROM scratch (and an image
# made by `docker import`, the CI base, has none anyway). MPL*: only for an image with EXTRAS=figures.
ENV PATH=/opt/clarke/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    LANG=C.UTF-8 \
    PYTHONUNBUFFERED=1 \
    MPLBACKEND=Agg \
    MPLCONFIGDIR=/tmp/matplotlib \
    CLARKE_ZENOH_CONNECT=tcp/127.0.0.1:7447

# Recordings and figures; the robot file, optional, goes to /config/robot.toml (see above).
VOLUME /data
WORKDIR /data
USER clarke

# Healthy while the service's liveliness token is alive on the Zenoh network (the service is
# PID 1 here; `clarke health` finds which one from its command line).
HEALTHCHECK --interval=10s --timeout=8s --start-period=20s --retries=3 \
    CMD ["/opt/clarke/bin/clarke", "health"]

ENTRYPOINT ["/opt/clarke/bin/clarke"]
CMD ["--help"]
