# zform container image: one process per container (`zform world ...` or `zform agent ...`).
#
# Installs zform from a directory of wheels in the build context, offline (`pip --no-index`).
# Build the wheelhouse first, then the image (repository root as the context):
#
#   pip wheel . -w docker/wheelhouse                  # zform + all dependencies (Python 3.11 host)
#   docker build -f docker/Dockerfile -t zform:latest .
#
# Online variant (dependencies from PyPI, only the zform wheel in the wheelhouse):
#   pip wheel --no-deps . -w docker/wheelhouse
#   docker build -f docker/Dockerfile --build-arg PIP_INSTALL_FLAGS= -t zform:latest .
#
# Without a registry, docker/build-offline.sh builds a Debian bookworm base with debootstrap
# and passes --build-arg BASE_IMAGE=zform-base:bookworm. No BuildKit-only syntax is used, so
# the legacy builder works too.
ARG BASE_IMAGE=python:3.11-slim

# ---------------------------------------------------------------- build stages
# deps: the venv with every dependency; project: zform installed on top, its own files
# gathered under /stage. The runtime copies them as two layers, so a change of the zform
# sources rebuilds a layer of kilobytes, not the ~330 MB scientific stack.
FROM ${BASE_IMAGE} AS deps
LABEL org.zform.stage=deps
# With the flat `pip wheel . -w docker/wheelhouse` layout both arguments name the same
# directory; build-offline.sh passes deps/ and project/ separately.
ARG WHEELHOUSE=docker/wheelhouse
ARG PIP_INSTALL_FLAGS=--no-index
# A venv works the same on python:3.11-slim and on Debian's python3, which refuses system-wide
# pip installs (PEP 668). Test suites of the scientific stack are never imported at run time.
COPY ${WHEELHOUSE}/ /tmp/wheelhouse/
RUN python3 -m venv /opt/zform \
 && /opt/zform/bin/python -m pip install --no-cache-dir --disable-pip-version-check \
        ${PIP_INSTALL_FLAGS} --find-links /tmp/wheelhouse /tmp/wheelhouse/*.whl \
 && /opt/zform/bin/python -m pip uninstall --yes --quiet setuptools zform \
 && find /opt/zform/lib -depth -type d -name tests -path '*/site-packages/*' \
        \( -path '*/numpy/*' -o -path '*/scipy/*' -o -path '*/matplotlib/*' -o -path '*/pandas/*' \
           -o -path '*/fontTools/*' -o -path '*/contourpy/*' -o -path '*/kiwisolver/*' \) \
        -exec rm -rf {} +

FROM deps AS venv
LABEL org.zform.stage=venv
ARG WHEELHOUSE=docker/wheelhouse
ARG PROJECT_WHEELHOUSE=${WHEELHOUSE}
ARG PIP_INSTALL_FLAGS=--no-index
COPY ${PROJECT_WHEELHOUSE}/ /tmp/project/
RUN /opt/zform/bin/python -m pip install --no-cache-dir --disable-pip-version-check \
        ${PIP_INSTALL_FLAGS} --find-links /tmp/project --find-links /tmp/wheelhouse zform \
 && /opt/zform/bin/python -c "import zform, zenoh, numpy, scipy, piqp, msgpack, msgspec, threadpoolctl, typer, numba, pydantic, zform.kernels._compiled" \
 && /opt/zform/bin/python -c "import importlib.metadata as md, os, shutil; \
[ (os.makedirs(os.path.dirname('/stage' + p), exist_ok=True), shutil.copy2(p, '/stage' + p)) \
  for p in (os.path.normpath(str(md.distribution('zform').locate_file(f))) \
            for f in md.distribution('zform').files) if os.path.isfile(p) ]"

# ---------------------------------------------------------------- runtime stage
FROM ${BASE_IMAGE}
LABEL org.opencontainers.image.title="zform" \
      org.opencontainers.image.description="Decentralized formation control with variable shapes (Turpin, Michael, Kumar, ICRA 2012) over Zenoh" \
      org.opencontainers.image.licenses="Apache-2.0"

# Fixed uid/gid so that bind-mounted output directories can be prepared for it on the host.
ARG ZFORM_UID=10001
ARG ZFORM_GID=10001
RUN groupadd --system --gid ${ZFORM_GID} zform \
 && useradd --system --uid ${ZFORM_UID} --gid zform --create-home --home-dir /home/zform \
        --shell /usr/sbin/nologin zform \
 && mkdir -p /out \
 && chown zform:zform /out

COPY --from=deps /opt/zform /opt/zform
COPY --from=venv /stage/ /
COPY docker/healthcheck.sh /opt/zform/bin/zform-healthcheck
COPY docker/seed_router.py /opt/zform/share/zform/seed_router.py

ENV PATH=/opt/zform/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    MPLBACKEND=Agg \
    MPLCONFIGDIR=/tmp/matplotlib \
    NUMBA_CACHE_DIR=/tmp/numba-cache \
    ZFORM_LISTEN=tcp/0.0.0.0:7447 \
    ZFORM_HEALTH_FILE=/tmp/zform-health

USER zform
WORKDIR /home/zform
# /out: report and plots of the world process; a named volume inherits the zform ownership.
VOLUME ["/out"]
# Zenoh: every process listens here so peers (and the health check) can reach it.
EXPOSE 7447/tcp

# Healthy iff this container's process is healthy on Zenoh, from the heartbeat file it writes
# (a shell test, no Python start per interval); ZFORM_HEALTH_PROBE=1 asks Zenoh from outside
# (`zform health`). See healthcheck.sh.
HEALTHCHECK --interval=5s --timeout=4s --start-period=15s --retries=3 \
    CMD ["/opt/zform/bin/zform-healthcheck"]

ENTRYPOINT ["zform"]
CMD ["--help"]
