#!/usr/bin/env bash
# Build a small Debian bookworm root filesystem with Python from Debian's own packages
# (mmdebstrap, no container registry needed) and import it into podman as a base image
# for deploy/Dockerfile:
#
#   deploy/build-base.sh                      # amd64 -> localhost/debian-bookworm-python:local
#   deploy/build-base.sh --arch arm64         # needs qemu-user-static + binfmt_misc on x86-64
#   deploy/build-base.sh --force              # rebuild even if the image exists
#
# Then: podman build --build-arg BASE_IMAGE=localhost/debian-bookworm-python:local \
#         -f deploy/Dockerfile -t hfgat:local .
#
# Idempotent: an existing image with the tag is kept unless --force; the root filesystem
# is written to a temporary directory that is removed on exit. Needs root (or a working
# `mmdebstrap --mode=unshare`), mmdebstrap and podman.
set -euo pipefail

ARCH=""
SUITE=bookworm
MIRROR=""                     # empty: mmdebstrap's default (deb.debian.org)
TAG=""
FORCE=0
PODMAN_FLAGS=(${PODMAN_FLAGS:---runtime runc --cgroup-manager cgroupfs})
PACKAGES=python3,python3-venv,python3-pip,ca-certificates,tini

usage() {
    sed -n '2,17p' "$0" | sed 's/^# \{0,1\}//'
    cat <<EOF
Options:
  --arch ARCH      Debian architecture: amd64 (default: this machine's), arm64, ...
  --suite SUITE    Debian suite (default $SUITE)
  --mirror URL     Debian mirror (default: mmdebstrap's)
  --tag TAG        image tag (default localhost/debian-$SUITE-python:local, with
                   -ARCH appended to "local" when ARCH is not this machine's)
  --force          rebuild and re-import even if TAG exists
Environment: PODMAN_FLAGS (default "--runtime runc --cgroup-manager cgroupfs").
EOF
}

while [ $# -gt 0 ]; do
    case "$1" in
        --arch) ARCH=$2; shift 2 ;;
        --suite) SUITE=$2; shift 2 ;;
        --mirror) MIRROR=$2; shift 2 ;;
        --tag) TAG=$2; shift 2 ;;
        --force) FORCE=1; shift ;;
        -h|--help) usage; exit 0 ;;
        *) echo "build-base: unknown option $1" >&2; usage >&2; exit 2 ;;
    esac
done

say() { echo "build-base: $*" >&2; }

for tool in mmdebstrap podman; do
    command -v "$tool" >/dev/null || { say "$tool not found (apt-get install $tool)"; exit 1; }
done
HOST_ARCH=$(dpkg --print-architecture 2>/dev/null || echo amd64)
ARCH=${ARCH:-$HOST_ARCH}
if [ -z "$TAG" ]; then
    TAG="localhost/debian-$SUITE-python:local"
    [ "$ARCH" = "$HOST_ARCH" ] || TAG="$TAG-$ARCH"
fi

if [ "$FORCE" = 0 ] && podman "${PODMAN_FLAGS[@]}" image exists "$TAG"; then
    say "$TAG exists already (use --force to rebuild)"
    exit 0
fi

if [ "$ARCH" != "$HOST_ARCH" ]; then
    # a foreign architecture's maintainer scripts run through qemu-user via binfmt_misc
    case "$ARCH" in
        arm64) qarch=aarch64 ;; armhf|armel) qarch=arm ;; *) qarch=$ARCH ;;
    esac
    if [ ! -e "/proc/sys/fs/binfmt_misc/qemu-$qarch" ]; then
        say "no binfmt_misc handler qemu-$qarch: install qemu-user-static and binfmt-support" \
            "(and mount binfmt_misc: mount -t binfmt_misc binfmt_misc /proc/sys/fs/binfmt_misc)"
        exit 1
    fi
fi

WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
ROOTFS="$WORK/rootfs.tar"

say "making a $SUITE/$ARCH root filesystem (minbase + $PACKAGES) with mmdebstrap"
# merged /usr through the usr-is-merged hook (as debootstrap does): without it apt pulls
# in usrmerge and with it perl (~45 MB)
HOOKS=$(dirname "$(command -v mmdebstrap)")/../share/mmdebstrap/hooks
[ -d "$HOOKS/merged-usr" ] || HOOKS=/usr/share/mmdebstrap/hooks
mm=(mmdebstrap --variant=minbase --arch="$ARCH" --include="$PACKAGES"
    --hook-dir="$HOOKS/merged-usr"
    --aptopt='APT::Install-Recommends "false"'
    --aptopt='APT::Install-Suggests "false"'
    # documentation, man pages and translations are not needed in a container
    --dpkgopt='path-exclude=/usr/share/man/*'
    --dpkgopt='path-exclude=/usr/share/doc/*'
    --dpkgopt='path-include=/usr/share/doc/*/copyright'
    --dpkgopt='path-exclude=/usr/share/info/*'
    --dpkgopt='path-exclude=/usr/share/locale/*'
    --dpkgopt='path-include=/usr/share/locale/locale.alias'
    # no byte-compiled files in the image; Python writes none at run time either
    --customize-hook='find "$1/usr/lib/python3" "$1/usr/lib/python3.11" -name __pycache__ -type d -prune -exec rm -rf {} + || true'
    "$SUITE" "$ROOTFS")
[ -n "$MIRROR" ] && mm+=("$MIRROR")
"${mm[@]}"

say "importing $(du -h "$ROOTFS" | cut -f1) root filesystem as $TAG"
podman "${PODMAN_FLAGS[@]}" import --arch "$ARCH" \
    --change 'ENV=LANG=C.UTF-8' \
    --change 'ENV=PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'CMD=["/usr/bin/python3"]' \
    --message "Debian $SUITE $ARCH minbase + $PACKAGES (mmdebstrap)" \
    "$ROOTFS" "$TAG" >/dev/null
say "done: $TAG, $(podman "${PODMAN_FLAGS[@]}" image inspect --format '{{.Size}}' "$TAG") bytes"
