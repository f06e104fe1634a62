#!/usr/bin/env bash
# Make a test certificate authority and certificates for zenoh mutual TLS.
#
#   docker/make-certs.sh OUT_DIR [CLIENT_NAME ...]
#
# OUT_DIR/ca.pem, ca.key          the test CA (keep ca.key off the robots)
# OUT_DIR/router.pem, router.key  the router's certificate: CN=router, with the subject
#                                 alternative names router, localhost, 127.0.0.1 and every
#                                 name in $ROUTER_SANS (comma-separated "DNS:host" / "IP:addr")
# OUT_DIR/<name>.pem, <name>.key  one client certificate per CLIENT_NAME (CN=<name>;
#                                 default: world recorder leader f1 f2)
#
# Keys are ECDSA P-256 in PKCS#8, written with mode 0600. For tests and demos only: a real
# deployment's CA lives offline and its certificates come from the site's own PKI.
set -euo pipefail

if [[ $# -lt 1 ]]; then
    echo "usage: $0 OUT_DIR [CLIENT_NAME ...]" >&2
    exit 2
fi
out=$1
shift
clients=("$@")
if [[ ${#clients[@]} -eq 0 ]]; then
    clients=(world recorder leader f1 f2)
fi
days=${CERT_DAYS:-30}

command -v openssl >/dev/null || { echo "openssl not found" >&2; exit 1; }
mkdir -p "$out"
umask 077
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

new_key() {
    openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null
}

# The CA: self-signed, allowed to sign leaf certificates only.
new_key "$out/ca.key"
openssl req -x509 -new -key "$out/ca.key" -sha256 -days "$days" \
    -subj "/CN=formation test CA" \
    -addext "basicConstraints=critical,CA:TRUE,pathlen:0" \
    -addext "keyUsage=critical,keyCertSign,cRLSign" \
    -out "$out/ca.pem"

# sign NAME SAN EXTENDED_KEY_USAGE: a leaf certificate for NAME signed by the CA.
sign() {
    local name=$1 san=$2 eku=$3
    new_key "$out/$name.key"
    openssl req -new -key "$out/$name.key" -subj "/CN=$name" -out "$tmp/$name.csr"
    cat >"$tmp/$name.ext" <<EOF
basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature
extendedKeyUsage=$eku
subjectAltName=$san
EOF
    openssl x509 -req -in "$tmp/$name.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" \
        -CAcreateserial -CAserial "$tmp/ca.srl" -sha256 -days "$days" \
        -extfile "$tmp/$name.ext" -out "$out/$name.pem" 2>/dev/null
}

router_san="DNS:router,DNS:localhost,IP:127.0.0.1"
if [[ -n ${ROUTER_SANS:-} ]]; then
    router_san="$router_san,$ROUTER_SANS"
fi
sign router "$router_san" "serverAuth"
for name in "${clients[@]}"; do
    if [[ ! $name =~ ^[A-Za-z0-9_-]+$ || $name == ca || $name == router ]]; then
        echo "bad client name: $name" >&2
        exit 2
    fi
    sign "$name" "DNS:$name" "clientAuth"
done
chmod 0644 "$out"/*.pem
echo "certificates in $out: ca.pem router.pem ${clients[*]/%/.pem}"
