#!/bin/sh
# A demo PKI for docker/compose.yaml: one CA, the router's and the viewers' certificates and
# one certificate per vehicle (ECDSA P-256, 825 days). The common name is the identity the
# router's access control knows (docker/zenohd.json5): navkf-service-<vehicle> may put on
# navkf/<vehicle>/** only, navkf-viewer reads. Production: your own CA, one certificate per
# host, keys generated where they are used.
#
#   sh docker/make-certs.sh docker/certs [VEHICLE ...]     # default vehicles: car1 car2
#   sh docker/make-certs.sh --add docker/certs VEHICLE ... # more vehicles, same CA
#
# Writes DIR/{router,viewer,service-<vehicle>...}/ (each with ca.pem and its own pair:
# router.pem/.key, viewer.pem/.key, service.pem/.key) and DIR/ca/. Refuses to overwrite an
# existing DIR (or, with --add, an existing vehicle). A new vehicle also needs its rule,
# subject and policy in docker/zenohd.json5. tests/deploy/test_container.py runs it and
# connects to a router with the result.
set -eu
add=0
if [ "${1:-}" = "--add" ]; then
  add=1
  shift
fi
dir=${1:?usage: make-certs.sh [--add] DIR [VEHICLE ...]}
shift
if [ $# -eq 0 ]; then
  [ "$add" = 1 ] && { echo "make-certs.sh: --add needs at least one VEHICLE" >&2; exit 2; }
  set -- car1 car2
fi
for vehicle in "$@"; do
  case $vehicle in
    *[!A-Za-z0-9_.-]* | "" | .* | -*)
      echo "make-certs.sh: $vehicle: a vehicle name is letters, digits, '_', '-', '.'" >&2
      exit 2 ;;
  esac
  if [ "$add" = 1 ] && [ -e "$dir/service-$vehicle" ]; then
    echo "make-certs.sh: $dir/service-$vehicle exists; remove it first" >&2
    exit 2
  fi
done
days=825
umask 077
if [ "$add" = 1 ]; then
  if [ ! -f "$dir/ca/ca.key" ]; then
    echo "make-certs.sh: $dir/ca/ca.key not found: --add needs the CA of an earlier run" >&2
    exit 2
  fi
else
  if [ -e "$dir" ]; then
    echo "make-certs.sh: $dir exists; remove it first (or --add vehicles to it)" >&2
    exit 2
  fi
  mkdir -p "$dir/ca"
  openssl ecparam -name prime256v1 -genkey -noout -out "$dir/ca/ca.key"
  openssl req -x509 -new -key "$dir/ca/ca.key" -sha256 -days "$days" -subj "/CN=navkf-ca" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    -out "$dir/ca/ca.pem"
fi

# folder, file stem, common name, subjectAltName (the router's must name the host clients
# dial: "router" on the compose network; localhost/127.0.0.1 for a local try)
issue() {
  folder=$1 stem=$2 cn=$3 san=$4
  mkdir -p "$dir/$folder"
  out="$dir/$folder/$stem"
  openssl ecparam -name prime256v1 -genkey -noout -out "$out.key.ec"
  openssl pkcs8 -topk8 -nocrypt -in "$out.key.ec" -out "$out.key"
  rm "$out.key.ec"
  openssl req -new -key "$out.key" -subj "/CN=$cn" -out "$out.csr"
  printf 'subjectAltName=%s\nbasicConstraints=critical,CA:FALSE\nextendedKeyUsage=serverAuth,clientAuth\n' \
    "$san" > "$out.ext"
  openssl x509 -req -in "$out.csr" -CA "$dir/ca/ca.pem" -CAkey "$dir/ca/ca.key" \
    -CAcreateserial -days "$days" -sha256 -extfile "$out.ext" -out "$out.pem" 2>/dev/null
  rm "$out.csr" "$out.ext"
  cp "$dir/ca/ca.pem" "$dir/$folder/ca.pem"
  chmod 0644 "$dir/$folder/ca.pem" "$out.pem"
  chmod 0755 "$dir/$folder"
  # the navkf containers run as uid 10001: let that user (only) read its key
  if [ "$folder" != router ]; then
    if [ "$(id -u)" = 0 ]; then
      chown 10001 "$out.key"
    else
      echo "make-certs.sh: as root, run: chown 10001 $out.key" >&2
    fi
  fi
}
if [ "$add" = 0 ]; then
  issue router router navkf-router "DNS:router,DNS:localhost,IP:127.0.0.1"
  issue viewer viewer navkf-viewer "DNS:viewer"
fi
for vehicle in "$@"; do
  issue "service-$vehicle" service "navkf-service-$vehicle" "DNS:navkf-$vehicle"
done
chmod 0755 "$dir"
echo "make-certs.sh: wrote $dir (keep $dir/ca/ca.key offline)"
