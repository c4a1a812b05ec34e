#!/usr/bin/env bash
# Make a private certificate authority and one certificate per host for zenoh's mutual TLS.
#
#   deploy/gen-certs.sh [-o OUTDIR] [-d DAYS] [-r EXTRA_ROBOT_SANS] [-f]
#
#   -o OUTDIR   where to write (default ./handover-pki); refuses to overwrite unless -f
#   -d DAYS     validity of the host certificates (default 365; the CA gets 10 years)
#   -r SANS     extra subjectAltNames for the robot PC's certificate (the router's server
#               certificate), comma separated, e.g. "IP:192.168.50.1,DNS:robot-pc.lab".
#               Always included: DNS:robot-pc, DNS:localhost, IP:127.0.0.1.
#   -f          overwrite OUTDIR
#
# Output: OUTDIR/ca/ca.key (keep it OFFLINE: whoever holds it can mint a robot certificate),
# OUTDIR/ca/ca.pem, and one directory per host (robot-pc, sensor-a, sensor-b, laptop) holding
# exactly what that host installs into /etc/handover/tls/: ca.pem, host.pem, host.key.
#
# The certificate's common name (CN) is the host's identity in the router's access control
# (deploy/zenoh/router.json5, subjects/cert_common_names): robot-pc, sensor-a, sensor-b, laptop.
# Keys are ECDSA P-256 in PKCS#8, which zenoh's TLS (rustls) reads.
set -euo pipefail

OUT=./handover-pki
DAYS=365
EXTRA_SANS=""
FORCE=0
while getopts "o:d:r:fh" opt; do
  case "$opt" in
    o) OUT=$OPTARG ;;
    d) DAYS=$OPTARG ;;
    r) EXTRA_SANS=$OPTARG ;;
    f) FORCE=1 ;;
    h) sed -n '2,21p' "$0"; exit 0 ;;
    *) sed -n '2,21p' "$0" >&2; exit 2 ;;
  esac
done

command -v openssl >/dev/null || { echo "gen-certs: openssl is not installed" >&2; exit 1; }
if [[ -e "$OUT/ca/ca.key" && $FORCE -ne 1 ]]; then
  echo "gen-certs: $OUT already holds a CA (use -f to overwrite)" >&2
  exit 1
fi
umask 077
mkdir -p "$OUT/ca"

newkey() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

# -- the CA --------------------------------------------------------------------------------------
newkey "$OUT/ca/ca.key"
openssl req -x509 -new -key "$OUT/ca/ca.key" -sha256 -days 3650 -subj "/O=handover/CN=handover-ca" \
  -addext "basicConstraints=critical,CA:TRUE,pathlen:0" \
  -addext "keyUsage=critical,keyCertSign,cRLSign" \
  -addext "subjectKeyIdentifier=hash" \
  -out "$OUT/ca/ca.pem"

# -- one certificate per host ----------------------------------------------------------------------
# host CN extendedKeyUsage subjectAltName
issue() {
  local host=$1 eku=$2 sans=$3 dir="$OUT/$1"
  mkdir -p "$dir"
  newkey "$dir/host.key"
  openssl req -new -key "$dir/host.key" -subj "/O=handover/CN=$host" -out "$dir/host.csr"
  cat >"$dir/ext.cnf" <<EOF
basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature,keyEncipherment
extendedKeyUsage=$eku
subjectAltName=$sans
subjectKeyIdentifier=hash
authorityKeyIdentifier=keyid
EOF
  openssl x509 -req -in "$dir/host.csr" -CA "$OUT/ca/ca.pem" -CAkey "$OUT/ca/ca.key" \
    -CAcreateserial -CAserial "$OUT/ca/ca.srl" -sha256 -days "$DAYS" -extfile "$dir/ext.cnf" \
    -out "$dir/host.pem" 2>/dev/null
  rm -f "$dir/host.csr" "$dir/ext.cnf"
  cp "$OUT/ca/ca.pem" "$dir/ca.pem"
  chmod 0640 "$dir/host.key"
  chmod 0644 "$dir/host.pem" "$dir/ca.pem"
  openssl verify -CAfile "$OUT/ca/ca.pem" "$dir/host.pem" >/dev/null
}

ROBOT_SANS="DNS:robot-pc,DNS:localhost,IP:127.0.0.1${EXTRA_SANS:+,$EXTRA_SANS}"
# The robot PC's router serves TLS (serverAuth) and its services connect to it (clientAuth).
issue robot-pc "serverAuth,clientAuth" "$ROBOT_SANS"
issue sensor-a "clientAuth" "DNS:sensor-a"
issue sensor-b "clientAuth" "DNS:sensor-b"
issue laptop "clientAuth" "DNS:laptop"
chmod 0644 "$OUT/ca/ca.pem"

echo "gen-certs: CA and host certificates in $OUT (valid $DAYS days)"
echo "  copy $OUT/<host>/{ca.pem,host.pem,host.key} to /etc/handover/tls/ on each host;"
echo "  keep $OUT/ca/ca.key offline."
