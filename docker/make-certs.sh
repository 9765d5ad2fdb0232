#!/bin/sh
# A demo PKI for docker/compose.yaml: one CA, the router's, the services' and the viewers'
# certificates (ECDSA P-256, 825 days). The common name is the identity the router's access
# control knows (docker/zenohd.json5): navkf-service, navkf-viewer. Production: your own CA,
# one certificate per host, keys generated where they are used.
#
#   sh docker/make-certs.sh docker/certs
#
# Writes DIR/{router,service,viewer}/ (each with ca.pem, <role>.pem, <role>.key) and DIR/ca/.
# Refuses to overwrite an existing DIR. tests/deploy/test_container.py runs it and connects
# to a router with the result.
set -eu
dir=${1:?usage: make-certs.sh DIR}
days=825
if [ -e "$dir" ]; then
  echo "make-certs.sh: $dir exists; remove it first" >&2
  exit 2
fi
umask 077
mkdir -p "$dir/ca" "$dir/router" "$dir/service" "$dir/viewer"

openssl ecparam -name prime256v1 -genkey -noout -out "$dir/ca/ca.key"
openssl req -x509 -new -key "$dir/ca/ca.key" -sha256 -days "$days" -subj "/CN=navkf-ca" \
  -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
  -out "$dir/ca/ca.pem"

# role, common name, subjectAltName (the router's must name the host clients dial: "router"
# on the compose network; localhost/127.0.0.1 for a local try)
issue() {
  role=$1 cn=$2 san=$3
  openssl ecparam -name prime256v1 -genkey -noout -out "$dir/$role/$role.key.ec"
  openssl pkcs8 -topk8 -nocrypt -in "$dir/$role/$role.key.ec" -out "$dir/$role/$role.key"
  rm "$dir/$role/$role.key.ec"
  openssl req -new -key "$dir/$role/$role.key" -subj "/CN=$cn" -out "$dir/$role/$role.csr"
  printf 'subjectAltName=%s\nbasicConstraints=critical,CA:FALSE\nextendedKeyUsage=serverAuth,clientAuth\n' \
    "$san" > "$dir/$role/$role.ext"
  openssl x509 -req -in "$dir/$role/$role.csr" -CA "$dir/ca/ca.pem" -CAkey "$dir/ca/ca.key" \
    -CAcreateserial -days "$days" -sha256 -extfile "$dir/$role/$role.ext" -out "$dir/$role/$role.pem" \
    2>/dev/null
  rm "$dir/$role/$role.csr" "$dir/$role/$role.ext"
  cp "$dir/ca/ca.pem" "$dir/$role/ca.pem"
  chmod 0644 "$dir/$role/ca.pem" "$dir/$role/$role.pem"
}
issue router navkf-router "DNS:router,DNS:localhost,IP:127.0.0.1"
issue service navkf-service "DNS:navkf"
issue viewer navkf-viewer "DNS:viewer"

# the navkf containers run as uid 10001: let that user (only) read its key
if [ "$(id -u)" = 0 ]; then
  chown 10001 "$dir/service/service.key" "$dir/viewer/viewer.key"
else
  echo "make-certs.sh: as root, run: chown 10001 $dir/service/service.key $dir/viewer/viewer.key" >&2
fi
chmod 0755 "$dir" "$dir/router" "$dir/service" "$dir/viewer"
echo "make-certs.sh: wrote $dir (keep $dir/ca/ca.key offline)"
