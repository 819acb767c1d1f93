# Sourced first by every device script: the device has no mujoco, so the wheels carried in
# .whl/ (../shared/tools/device-wheels.sh) are installed into /tmp/site and put on the path;
# then `device_card` can print the card and the cores each figure was measured on.
# `source experiments/device/setup.sh`: without .whl (a CPU dry run) the installed packages
# serve. `source experiments/device/setup.sh --require-wheels`: without .whl, exit 1.
# A script started by one that already installed them (MJXGP_WHEELS=/tmp/site) installs nothing.
SITE=/tmp/site
if [ "${MJXGP_WHEELS:-}" != "$SITE" ] && { [ -d .whl ] || [ "${1:-}" = --require-wheels ]; }; then
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
    --target "$SITE" .whl/*.whl || exit 1
  export PYTHONPATH=$SITE:$PWD MJXGP_WHEELS=$SITE
fi

device_card() {  # the card (or that there is none) and the number of CPU cores
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>/dev/null \
    || echo "no GPU (nvidia-smi not found)"
  echo "cores: $(nproc)"
}

pack_jax_cache() {  # .jaxcache into $OUT/jaxcache.tar.gz when under 16 MB (carry limit 64 MiB)
  # Unpacked in the repository root and carried as .jaxcache, it lets the next call on the same
  # card and versions load the compiled programs; on another card it misses, and XLA compiles.
  if [ -d .jaxcache ] && [ "$(du -sm .jaxcache | cut -f1)" -lt 16 ]; then
    tar czf "$OUT/jaxcache.tar.gz" .jaxcache && echo "compile cache: $OUT/jaxcache.tar.gz"
  fi
}
