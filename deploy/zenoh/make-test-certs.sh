#!/bin/sh
# Write a throwaway certificate authority and a server certificate for "localhost" into DIR, for trying
# router-tls.json5 / client-tls.json5 and for the tests. NOT for a real deployment: the CA key lies next to
# the certificates, nothing is password-protected, and the certificates live 30 days.
#
#   deploy/zenoh/make-test-certs.sh DIR [NAME]
#
# NAME (default localhost) is the server's DNS name, the one clients put in tls/NAME:PORT. Writes
#   DIR/ca.pem DIR/ca-key.pem           the CA (root_ca_certificate of both ends)
#   DIR/server.pem DIR/server-key.pem   the router's certificate (signed by the CA) and private key
set -eu
if [ $# -lt 1 ] || [ $# -gt 2 ]; then
    echo "usage: $0 DIR [NAME]   (writes ca.pem, ca-key.pem, server.pem, server-key.pem into DIR)" >&2
    exit 2
fi
if ! command -v openssl >/dev/null 2>&1; then
    echo "$0: openssl not found: install it (apt-get install openssl)" >&2
    exit 1
fi
dir=$1
name=${2:-localhost}
mkdir -p "$dir"
umask 077
ext="$dir/server.ext"
{
    echo "basicConstraints=critical,CA:FALSE"
    echo "keyUsage=critical,digitalSignature,keyEncipherment"
    echo "extendedKeyUsage=serverAuth"
    echo "subjectAltName=DNS:$name"
} >"$ext"
openssl req -x509 -newkey rsa:2048 -nodes -days 30 -subj "/CN=swarm test CA" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    -keyout "$dir/ca-key.pem" -out "$dir/ca.pem" 2>/dev/null
openssl req -newkey rsa:2048 -nodes -subj "/CN=$name" -keyout "$dir/server-key.pem" -out "$dir/server.csr" 2>/dev/null
openssl x509 -req -in "$dir/server.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca-key.pem" -CAcreateserial -days 30 \
    -extfile "$ext" -out "$dir/server.pem" 2>/dev/null
rm -f "$dir/server.csr" "$dir/ca.srl" "$ext"
chmod 644 "$dir/ca.pem" "$dir/server.pem"
echo "wrote $dir/ca.pem, $dir/ca-key.pem, $dir/server.pem, $dir/server-key.pem (server name $name)"
