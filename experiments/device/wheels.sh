#!/usr/bin/env bash
# Fill .whl/ for the device calls: ../shared/tools/device-wheels.sh, then drop the wheels that no
# device script needs (PyOpenGL and websockets, 3.3 MB: only rendering and the studio import
# them, and no device call renders; `import mujoco` needs glfw, MJX needs trimesh), and rewrite
# mujoco and mujoco-mjx without the parts no device call imports (slim_wheels.py: 34 MB of
# wheels become 13 MB). A call carries at most 64 MiB, the wheels and every committed file
# included (experiments/device/carry_size.sh counts them).
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
bash ../shared/tools/device-wheels.sh "$@" >/dev/null
rm -f .whl/pyopengl-*.whl .whl/PyOpenGL-*.whl .whl/websockets-*.whl
python3 experiments/device/slim_wheels.py .whl
ls .whl
du -sh .whl
