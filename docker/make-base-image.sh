#!/usr/bin/env bash
# Make a local base image for docker/Dockerfile where Docker Hub (python:3.11-slim) is not
# reachable: Debian bookworm (Python 3.11) from Debian's own packages with debootstrap, the
# machine's CA bundle copied in so pip works inside the build. Needs root, debootstrap and a
# running Docker engine.
#
#   sudo docker/make-base-image.sh [TAG]        # default TAG: panelnav-base:bookworm
#   docker compose -f docker/compose.yaml build --build-arg BASE_IMAGE=panelnav-base:bookworm
#
# The Debian mirror is the machine's own (its apt sources), or DEBIAN_MIRROR. Nothing is kept
# but the image: the root file system is made in a temporary folder and removed.
set -euo pipefail

tag="${1:-panelnav-base:bookworm}"
suite="${DEBIAN_SUITE:-bookworm}"
ca_bundle="${CA_BUNDLE:-/etc/ssl/certs/ca-certificates.crt}"

mirror="${DEBIAN_MIRROR:-}"
if [[ -z "$mirror" ]]; then  # the first Debian URI of the machine's apt sources (deb822 or one-line)
    mirror="$(sed -n 's/^URIs:[[:space:]]*\([^[:space:]]*\/debian\)[[:space:]]*$/\1/p' \
                /etc/apt/sources.list.d/*.sources 2>/dev/null | head -n 1 || true)"
fi
if [[ -z "$mirror" && -f /etc/apt/sources.list ]]; then
    mirror="$(awk '$1 == "deb" && $2 ~ /\/debian\/?$/ {print $2; exit}' /etc/apt/sources.list)"
fi
if [[ -z "$mirror" ]]; then
    echo "make-base-image: no Debian mirror in the apt sources; set DEBIAN_MIRROR" >&2
    exit 2
fi
for tool in debootstrap docker tar; do
    command -v "$tool" > /dev/null || { echo "make-base-image: $tool is not installed" >&2; exit 2; }
done
[[ -r "$ca_bundle" ]] || { echo "make-base-image: no CA bundle at $ca_bundle (set CA_BUNDLE)" >&2; exit 2; }

root="$(mktemp -d /tmp/panelnav-base.XXXXXX)"
trap 'rm -rf "$root"' EXIT

debootstrap --variant=minbase --include=python3,python3-venv,python-is-python3,ca-certificates \
    "$suite" "$root" "$mirror"

cp "$ca_bundle" "$root/etc/ssl/certs/ca-certificates.crt"
printf '[global]\ncert = /etc/ssl/certs/ca-certificates.crt\n' > "$root/etc/pip.conf"
rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/*.bin "$root"/var/cache/apt/archives/*.deb

tar -C "$root" --numeric-owner -c . | docker import \
    --change 'ENV LANG=C.UTF-8' \
    --change 'ENV SSL_CERT_FILE=/etc/ssl/certs/ca-certificates.crt' \
    --change 'ENV PIP_CERT=/etc/ssl/certs/ca-certificates.crt' \
    --change 'CMD ["python3"]' \
    --message "panelnav base: Debian $suite (debootstrap) with Python 3" - "$tag" > /dev/null
echo "made $tag"
