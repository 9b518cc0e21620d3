#!/usr/bin/env bash
# Build the zform container image without any container registry.
#
#   (a) base image  zform-base:bookworm  from debootstrap (Debian mirror only), cached as a tarball
#   (b) wheelhouse  docker/wheelhouse/   zform wheel (with its compiled kernels) + manylinux cp311
#                                        wheels of every dependency
#   (c) image       zform:latest         docker/Dockerfile with BASE_IMAGE=zform-base:bookworm
#
# Every stage is cached; a second run with unchanged inputs takes seconds.
#
# Environment (all optional):
#   ZFORM_CACHE          cache directory                  (default: $HOME/.cache/zform)
#   ZFORM_BASE_IMAGE     tag of the local base image      (default: zform-base:bookworm)
#   ZFORM_IMAGE          tag of the final image           (default: zform:latest)
#   ZFORM_DEBIAN_MIRROR  Debian mirror for debootstrap    (default: http://deb.debian.org/debian)
#   ZFORM_PYTHON         host Python used to run pip      (default: python3)
#   ZFORM_ARCH           target machine, uname -m style   (default: host's uname -m)
#   ZFORM_REBUILD_BASE=1 force stage (a) even if the base image exists
set -euo pipefail

readonly SCRIPT_DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
readonly REPO_ROOT="$(cd "${SCRIPT_DIR}/.." && pwd)"
readonly CACHE_DIR="${ZFORM_CACHE:-${HOME}/.cache/zform}"
readonly BASE_IMAGE="${ZFORM_BASE_IMAGE:-zform-base:bookworm}"
readonly IMAGE="${ZFORM_IMAGE:-zform:latest}"
readonly MIRROR="${ZFORM_DEBIAN_MIRROR:-http://deb.debian.org/debian}"
readonly PYTHON="${ZFORM_PYTHON:-python3}"
readonly ARCH="${ZFORM_ARCH:-$(uname -m)}"
readonly SUITE="bookworm"
# bookworm: python3 is 3.11 and glibc is 2.36; the wheels must match both.
readonly PY_VERSION="3.11"
readonly PY_ABI="cp311"
readonly GLIBC_MAX_MINOR=36
readonly BASE_PACKAGES="python3,python3-venv,python3-pip,ca-certificates"
readonly WHEELHOUSE="${SCRIPT_DIR}/wheelhouse"

log() { printf '[build-offline] %s\n' "$*" >&2; }
die() { log "ERROR: $*"; exit 1; }
now() { date +%s.%N; }
elapsed() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f", b - a }'; }
sha() { sha256sum | cut -c1-16; }

SUDO=""
if [[ "$(id -u)" -ne 0 ]]; then
    command -v sudo >/dev/null || die "stage (a) needs root (debootstrap, chroot); install sudo or run as root"
    SUDO="sudo"
fi

mkdir -p "${CACHE_DIR}"
# Serialise concurrent runs (e.g. a pytest session and a manual build) on the shared cache.
exec 9>"${CACHE_DIR}/build.lock"
flock 9

docker info >/dev/null 2>&1 || die "no Docker engine answers 'docker info'"

# --------------------------------------------------------------------------- (a) base image
stage_base() {
    local t0 key tarball current rootfs
    t0="$(now)"
    # The key changes when the recipe changes, so a stale base image is rebuilt, not reused
    # (bump the trailing recipe version when the slimming below changes).
    key="$(printf '%s|%s|%s|%s|v3' "${SUITE}" "${ARCH}" "minbase" "${BASE_PACKAGES}" | sha)"
    current="$(docker image inspect -f '{{ index .Config.Labels "org.zform.base-key" }}' \
        "${BASE_IMAGE}" 2>/dev/null || true)"
    if [[ "${current}" == "${key}" && "${ZFORM_REBUILD_BASE:-0}" != "1" ]]; then
        log "stage a: base image ${BASE_IMAGE} exists (key ${key}): cached, $(elapsed "${t0}") s"
        return
    fi
    tarball="${CACHE_DIR}/rootfs-${SUITE}-${ARCH}-${key}.tar.gz"
    if [[ ! -s "${tarball}" ]]; then
        if ! command -v debootstrap >/dev/null; then
            log "stage a: installing debootstrap with apt-get"
            ${SUDO} apt-get update -qq
            ${SUDO} env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends debootstrap
        fi
        rootfs="$(mktemp -d "${CACHE_DIR}/rootfs.XXXXXX")"
        # shellcheck disable=SC2064  # expand now: the trap must remove this very directory
        trap "${SUDO} umount -R '${rootfs}/proc' '${rootfs}/sys' 2>/dev/null || true; ${SUDO} rm -rf '${rootfs}'" EXIT
        log "stage a: debootstrap --variant=minbase ${SUITE} from ${MIRROR} (a few minutes)"
        ${SUDO} debootstrap --variant=minbase --include="${BASE_PACKAGES}" \
            "${SUITE}" "${rootfs}" "${MIRROR}" >"${CACHE_DIR}/debootstrap.log" 2>&1 \
            || die "debootstrap failed; see ${CACHE_DIR}/debootstrap.log"
        # Slim the rootfs: package caches and lists, docs, man pages; the host's resolver and
        # hostname must not leak into the image (Docker bind-mounts its own at run time).
        ${SUDO} chroot "${rootfs}" apt-get clean
        ${SUDO} rm -rf "${rootfs}"/var/lib/apt/lists/* "${rootfs}"/var/cache/apt/*.bin \
            "${rootfs}"/usr/share/doc/* "${rootfs}"/usr/share/man/* "${rootfs}"/usr/share/info/* \
            "${rootfs}"/usr/share/locale/* \
            "${rootfs}"/var/log/*.log "${rootfs}"/var/log/apt/* "${rootfs}"/tmp/* \
            "${rootfs}"/etc/resolv.conf "${rootfs}"/etc/hostname
        ${SUDO} tar -C "${rootfs}" --numeric-owner --exclude='./dev/*' --exclude='./proc/*' \
            --exclude='./sys/*' -czf "${tarball}.part" .
        ${SUDO} chown "$(id -u):$(id -g)" "${tarball}.part"
        mv "${tarball}.part" "${tarball}"
        ${SUDO} rm -rf "${rootfs}"
        trap - EXIT
        log "stage a: rootfs cached at ${tarball}"
    else
        log "stage a: reusing cached rootfs ${tarball}"
    fi
    docker import \
        --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
        --change 'ENV LANG=C.UTF-8' \
        --change "LABEL org.zform.base-key=${key}" \
        --change "LABEL org.opencontainers.image.description=\"Debian ${SUITE} minbase with python3 for zform\"" \
        --change 'CMD ["/bin/bash"]' \
        "${tarball}" "${BASE_IMAGE}" >/dev/null
    log "stage a: imported ${BASE_IMAGE}: $(elapsed "${t0}") s"
}

# --------------------------------------------------------------------------- (b) wheelhouse
# Files that go into the zform wheel; copied to a scratch directory so that building the wheel
# never writes build/ or *.egg-info into the working tree.
list_sources() {
    (
        cd "${REPO_ROOT}"
        for path in pyproject.toml setup.cfg setup.py README* LICENSE*; do
            if [[ -f "${path}" ]]; then printf "%s\n" "${path}"; fi
        done
        find zform -type f ! -path '*/__pycache__/*' ! -name '*.pyc' ! -name '*.so'
    ) | LC_ALL=C sort -u
}

stage_sources() {
    local dest="$1" path
    while IFS= read -r path; do
        mkdir -p "${dest}/$(dirname "${path}")"
        cp -p "${REPO_ROOT}/${path}" "${dest}/${path}"
    done < <(list_sources)
    # pyproject.toml names readme = "README.md"; a missing readme must not stop the build.
    [[ -f "${dest}/README.md" ]] || printf 'zform\n' >"${dest}/README.md"
}

stage_wheels() {
    local t0 deps_key src_key deps_dir src_dir zform_dir scratch platforms=() minor
    t0="$(now)"
    command -v "${PYTHON}" >/dev/null || die "host Python '${PYTHON}' not found"

    # Project wheel, keyed by the content of every file that goes into it.
    src_key="$(cd "${REPO_ROOT}" && list_sources | xargs -d '\n' sha256sum | sha)"
    zform_dir="${CACHE_DIR}/wheels/zform-${src_key}"
    if compgen -G "${zform_dir}/zform-*.whl" >/dev/null; then
        log "stage b: zform wheel cached (sources ${src_key})"
    else
        scratch="$(mktemp -d)"
        stage_sources "${scratch}/src"
        # A fixed timestamp makes the wheel byte-identical for identical sources, so Docker's
        # layer cache also hits when only the wheel's build time would differ.
        SOURCE_DATE_EPOCH=315532800 "${PYTHON}" -m pip wheel --quiet --no-deps \
            --wheel-dir "${scratch}/out" "${scratch}/src"
        mkdir -p "${zform_dir}.part" && mv "${scratch}"/out/zform-*.whl "${zform_dir}.part/"
        rm -rf "${zform_dir}" && mv "${zform_dir}.part" "${zform_dir}"
        rm -rf "${scratch}"
        log "stage b: built $(basename "${zform_dir}"/zform-*.whl)"
    fi

    # Dependency wheels, keyed by pyproject.toml (which pins the requirement ranges) and the
    # target platform. Downloaded for the container's interpreter and glibc, not the host's:
    # binary wheels only, so nothing is compiled and no build tools reach the image.
    deps_key="$(cat "${REPO_ROOT}/pyproject.toml" <(printf '%s|%s|%s' "${PY_ABI}" "${ARCH}" \
        "${GLIBC_MAX_MINOR}") | sha)"
    deps_dir="${CACHE_DIR}/wheels/deps-${deps_key}"
    if [[ -f "${deps_dir}/.complete" ]]; then
        log "stage b: dependency wheels cached (pyproject ${deps_key})"
    else
        for ((minor = GLIBC_MAX_MINOR; minor >= 17; minor--)); do
            platforms+=(--platform "manylinux_2_${minor}_${ARCH}")
        done
        platforms+=(--platform "manylinux2014_${ARCH}" --platform "manylinux2010_${ARCH}"
            --platform "manylinux1_${ARCH}")
        # The zform wheel carries its compiled kernels, built on this host (linux_<arch>; the
        # Dockerfile imports them in the image); the index has no linux_ wheels of others.
        platforms+=(--platform "linux_${ARCH}")
        rm -rf "${deps_dir}.part" && mkdir -p "${deps_dir}.part"
        log "stage b: downloading dependency wheels for ${PY_ABI} ${ARCH} from the package index"
        "${PYTHON}" -m pip download --quiet --only-binary=:all: "${platforms[@]}" \
            --python-version "${PY_VERSION}" --implementation cp --abi "${PY_ABI}" \
            --find-links "${zform_dir}" --dest "${deps_dir}.part" "${zform_dir}"/zform-*.whl
        rm -f "${deps_dir}.part"/zform-*.whl
        touch "${deps_dir}.part/.complete"
        rm -rf "${deps_dir}" && mv "${deps_dir}.part" "${deps_dir}"
    fi

    # Assemble the build context's wheelhouse: dependencies in deps/, the one zform wheel in
    # project/, so that Docker caches the dependency layer across source changes.
    rm -rf "${WHEELHOUSE}"
    mkdir -p "${WHEELHOUSE}/deps" "${WHEELHOUSE}/project"
    cp -p "${deps_dir}"/*.whl "${WHEELHOUSE}/deps/"
    cp -p "${zform_dir}"/zform-*.whl "${WHEELHOUSE}/project/"
    # The wheelhouse is a build artefact: keep it out of version control.
    printf '*\n' >"${WHEELHOUSE}/.gitignore"
    # Wheels of superseded sources are useless: keep only the current one.
    find "${CACHE_DIR}/wheels" -maxdepth 1 -name 'zform-*' ! -path "${zform_dir}" \
        -exec rm -rf {} +
    log "stage b: wheelhouse $(find "${WHEELHOUSE}" -name '*.whl' | wc -l) wheels," \
        "$(du -sh "${WHEELHOUSE}" | cut -f1): $(elapsed "${t0}") s"
}

# --------------------------------------------------------------------------- (c) image
stage_image() {
    local t0 args
    t0="$(now)"
    args=(--build-arg "BASE_IMAGE=${BASE_IMAGE}" --build-arg "WHEELHOUSE=docker/wheelhouse/deps"
        --build-arg "PROJECT_WHEELHOUSE=docker/wheelhouse/project" -f "${SCRIPT_DIR}/Dockerfile")
    # No BuildKit-only syntax in the Dockerfile, so the legacy builder (no buildx here) works.
    # The venv stage is tagged so that it stays as layer cache while superseded copies of it,
    # now untagged, can be pruned: repeated builds do not pile up 600 MB dangling images.
    {
        docker build --target venv -t "${IMAGE%:*}-build-cache:venv" "${args[@]}" "${REPO_ROOT}" \
            && docker build -t "${IMAGE}" "${args[@]}" "${REPO_ROOT}"
    } >"${CACHE_DIR}/docker-build.log" 2>&1 \
        || { cat "${CACHE_DIR}/docker-build.log" >&2; die "docker build failed"; }
    # Superseded (now untagged) build stages and images of this Dockerfile only.
    docker image prune --force --filter "label=org.zform.stage" >/dev/null
    docker image prune --force --filter "label=org.opencontainers.image.title=zform" >/dev/null
    log "stage c: image ${IMAGE} ($(docker image inspect -f '{{ .Size }}' "${IMAGE}" \
        | awk '{ printf "%.0f MB", $1 / 1e6 }')): $(elapsed "${t0}") s"
}

T_START="$(now)"
stage_base
stage_wheels
stage_image
log "done: ${IMAGE} in $(elapsed "${T_START}") s"
