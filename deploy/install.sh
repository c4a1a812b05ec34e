#!/usr/bin/env bash
# Install the handover services of ONE host of the cell (run it on each host, as root).
#
#   deploy/install.sh --host HOST [--tls DIR] [--sim] [--robot-pc-ip ADDR]
#                     [--prefix DIR] [--destdir DIR] [--extras LIST] [--no-venv] [--no-enable]
#
#   --host HOST        robot-pc | sensor-a | sensor-b | laptop
#   --tls DIR          this host's certificates, as deploy/gen-certs.sh wrote them
#                      (DIR/ca.pem, DIR/host.pem, DIR/host.key) → /etc/handover/tls/
#   --sim              simulated sensors and arm, plus the world service on the robot PC
#                      (services/<instance>/config.toml, deployment = "simulation") instead
#                      of the real hardware (services/<instance>/real.toml, deployment =
#                      "real": refuses to start without a live Kinect, the Baxter backend,
#                      and the calibration file /etc/handover/calibration.json)
#   --robot-pc-ip ADDR add "ADDR robot-pc" to /etc/hosts (when "robot-pc" has no DNS name)
#   --prefix DIR       install prefix (default /opt/handover; the venv is DIR/venv)
#   --destdir DIR      stage everything under DIR (packaging, tests): no user is created,
#                      systemctl is not called, /etc/hosts is not touched
#   --extras LIST      comma-separated pip extras of the project to install too:
#                      k4abt (live Azure Kinects through pykinect_azure; the Sensor and Body
#                      Tracking SDKs come from Microsoft's packages), cluster (sweeps on a
#                      Dask cluster: deploy/README.md), test (the test suite)
#   --no-venv          do not create or update the virtualenv (it must exist already)
#   --no-enable        install the units but do not enable or start them
#
# What runs where (the design card):
#   robot-pc  handover-router, handover@fusion, handover@planner, handover@arm_ctrl,
#             handover-recorder (+ handover@world with --sim)
#   sensor-a  handover@kinect_top         sensor-b  handover@kinect_bottom
#   laptop    no service: `handover-monitor` (zenoh client, subscribe only)
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
src=$(cd "$here/.." && pwd)

HOST="" TLS="" SIM=0 ROBOT_IP="" PREFIX=/opt/handover DESTDIR="" VENV=1 ENABLE=1 EXTRAS=""
usage() { sed -n '2,32p' "${BASH_SOURCE[0]}"; }
while [[ $# -gt 0 ]]; do
  case "$1" in
    --host|--tls|--robot-pc-ip|--prefix|--destdir|--extras)
      if [[ $# -lt 2 || "$2" == --* ]]; then
        echo "install: $1 needs a value" >&2; usage >&2; exit 2
      fi ;;&
    --host) HOST=$2; shift 2 ;;
    --tls) TLS=$2; shift 2 ;;
    --sim) SIM=1; shift ;;
    --robot-pc-ip) ROBOT_IP=$2; shift 2 ;;
    --prefix) PREFIX=$2; shift 2 ;;
    --destdir) DESTDIR=$2; shift 2 ;;
    --extras) EXTRAS=$2; shift 2 ;;
    --no-venv) VENV=0; shift ;;
    --no-enable) ENABLE=0; shift ;;
    -h|--help) usage; exit 0 ;;
    *) echo "install: unknown option $1" >&2; usage >&2; exit 2 ;;
  esac
done

case "$HOST" in
  robot-pc) instances=(fusion planner arm_ctrl); units=(handover-router.service handover-recorder.service)
            [[ $SIM -eq 1 ]] && instances+=(world) ;;
  sensor-a) instances=(kinect_top); units=() ;;
  sensor-b) instances=(kinect_bottom); units=() ;;
  laptop)   instances=(); units=() ;;
  *) echo "install: --host must be robot-pc, sensor-a, sensor-b or laptop" >&2; exit 2 ;;
esac
# The valid extras are the project's own ([project.optional-dependencies] in pyproject.toml).
valid_extras=$(sed -n '/^\[project.optional-dependencies\]/,/^\[/{s/^\([a-z0-9_-]*\) *=.*/\1/p}' \
  "$src/pyproject.toml" | paste -sd' ')
if [[ -n "$EXTRAS" ]]; then
  IFS=, read -ra wanted <<<"$EXTRAS"
  for x in "${wanted[@]}"; do
    if [[ ! " $valid_extras " == *" $x "* ]]; then
      echo "install: unknown extra '$x' in --extras (valid: ${valid_extras// /, })" >&2
      exit 2
    fi
  done
fi
if [[ -n "$EXTRAS" && $VENV -eq 0 ]]; then
  echo "install: --extras installs into the virtualenv; it cannot go with --no-venv" >&2
  exit 2
fi
if [[ -z "$DESTDIR" && $(id -u) -ne 0 ]]; then
  echo "install: run as root (or stage with --destdir)" >&2
  exit 1
fi

root=${DESTDIR%/}
etc=$root/etc/handover
unitdir=$root/etc/systemd/system
bin=$PREFIX/venv/bin/handover
say() { echo "install[$HOST]: $*"; }

# -- user ----------------------------------------------------------------------------------------
if [[ -z "$DESTDIR" ]] && ! id handover >/dev/null 2>&1; then
  say "creating system user handover"
  useradd --system --user-group --home-dir /var/lib/handover --shell /usr/sbin/nologin handover
  for g in plugdev video; do getent group "$g" >/dev/null && usermod -aG "$g" handover; done
fi
own() { [[ -z "$DESTDIR" ]] && chown "$@" || true; }

# -- the software --------------------------------------------------------------------------------
if [[ $VENV -eq 1 ]]; then
  say "virtualenv $root$PREFIX/venv ← $src"
  python3 -m venv "$root$PREFIX/venv"
  "$root$PREFIX/venv/bin/pip" install --quiet --upgrade pip
  "$root$PREFIX/venv/bin/pip" install --quiet "$src${EXTRAS:+[$EXTRAS]}"
fi
install -d -m 0755 "$root$PREFIX/share/deploy"
cp -r "$here/README.md" "$here/systemd" "$here/zenoh" "$here/env" "$here/sysctl" \
  "$root$PREFIX/share/deploy/"

# -- configuration -------------------------------------------------------------------------------
install -d -m 0755 "$etc" "$etc/zenoh" "$etc/services"
install -m 0644 "$here/env/$HOST.env" "$etc/host.env"
install -m 0644 "$here/zenoh/$HOST.json5" "$etc/zenoh/$HOST.json5"
if [[ "$HOST" == robot-pc ]]; then
  install -m 0644 "$here/env/router.env" "$etc/router.env"
  install -m 0644 "$here/zenoh/router.json5" "$etc/zenoh/router.json5"
fi
# The settings say which deployment they are; a real one refuses simulated parts.
settings_file=real.toml
[[ $SIM -eq 1 ]] && settings_file=config.toml
for i in "${instances[@]}"; do
  install -m 0644 "$src/services/$i/$settings_file" "$etc/services/$i.toml"
done

if [[ -n "$TLS" ]]; then
  for f in ca.pem host.pem host.key; do
    [[ -f "$TLS/$f" ]] || { echo "install: $TLS/$f is missing (see deploy/gen-certs.sh)" >&2; exit 1; }
  done
  install -d -m 0750 "$etc/tls"
  install -m 0644 "$TLS/ca.pem" "$etc/tls/ca.pem"
  install -m 0644 "$TLS/host.pem" "$etc/tls/host.pem"
  install -m 0640 "$TLS/host.key" "$etc/tls/host.key"
  own root:handover "$etc/tls" "$etc/tls/host.key"
  cn=$(openssl x509 -in "$etc/tls/host.pem" -noout -subject -nameopt multiline | sed -n 's/ *commonName *= *//p')
  [[ "$cn" == "$HOST" ]] || say "WARNING: host.pem is for CN=$cn, not $HOST (access control goes by CN)"
elif [[ ! -f "$etc/tls/host.pem" ]]; then
  say "WARNING: no certificates in $etc/tls yet (--tls DIR): zenoh will refuse to connect"
fi

if [[ -n "$ROBOT_IP" && -z "$DESTDIR" ]] && ! grep -qE "^[^#]*[[:space:]]robot-pc([[:space:]]|$)" /etc/hosts; then
  say "adding '$ROBOT_IP robot-pc' to /etc/hosts"
  echo "$ROBOT_IP robot-pc" >>/etc/hosts
fi

# -- kernel: detect a dead cell link in seconds (deploy/sysctl/90-handover.conf); keep the -------
# -- real-time throttling on under the services' SCHED_FIFO (91-handover-rt.conf) ----------------
if [[ "$HOST" != laptop ]]; then
  install -d -m 0755 "$root/etc/sysctl.d"
  for f in 90-handover.conf 91-handover-rt.conf; do
    install -m 0644 "$here/sysctl/$f" "$root/etc/sysctl.d/$f"
    [[ -z "$DESTDIR" ]] && sysctl -q -p "/etc/sysctl.d/$f"
  done
fi

# -- units ---------------------------------------------------------------------------------------
unit_files=()
[[ ${#instances[@]} -gt 0 ]] && unit_files+=(handover.target handover@.service)
unit_files+=("${units[@]}")
[[ ${#unit_files[@]} -gt 0 ]] && install -d -m 0755 "$unitdir"
for u in "${unit_files[@]}"; do
  sed "s#/opt/handover/venv/bin/handover#$bin#g; s#/opt/handover/share#$PREFIX/share#g" \
    "$here/systemd/$u" >"$unitdir/$u"
  chmod 0644 "$unitdir/$u"
done
enable=()
[[ ${#unit_files[@]} -gt 0 ]] && enable+=(handover.target "${units[@]}")
for i in "${instances[@]}"; do enable+=("handover@$i.service"); done

if [[ "$HOST" == laptop ]]; then
  install -d -m 0755 "$root$PREFIX/bin"
  cat >"$root$PREFIX/bin/handover-monitor" <<EOF
#!/bin/sh
# The live view of the cell from the laptop (subscribe only). Needs read access to
# /etc/handover/tls/host.key: add yourself to the handover group.
set -a; . /etc/handover/host.env; set +a
exec $bin monitor "\$@"
EOF
  chmod 0755 "$root$PREFIX/bin/handover-monitor"
fi

if [[ -z "$DESTDIR" ]] && command -v systemctl >/dev/null && [[ -d /run/systemd/system ]]; then
  systemctl daemon-reload
  if [[ $ENABLE -eq 1 && ${#enable[@]} -gt 0 ]]; then
    say "enabling and starting: ${enable[*]}"
    systemctl enable "${enable[@]}"
    systemctl restart handover.target "${enable[@]:1}"
  fi
fi
if [[ ${#enable[@]} -gt 0 ]]; then
  say "done: ${enable[*]}"
else
  say "done: no service on this host; watch the cell with $PREFIX/bin/handover-monitor"
fi
