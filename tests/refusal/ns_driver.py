"""Run one ``csdw`` command with ``--out`` on a private tmpfs (read-only or full).

Invoked as ``unshare --user --map-root-user --mount python ns_driver.py SPEC.json`` by
``test_os_faults``: the mount exists only in that namespace, so the checks run here
and the result comes back as JSON on stdout.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

sys.path[:0] = [str(Path(__file__).parent), str(Path(__file__).parent.parent)]
from refusal_support import ENV, tree  # noqa: E402


def main() -> int:
    spec = json.loads(Path(sys.argv[1]).read_text())
    area = Path(spec["area"])
    subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={spec['size']}", "tmpfs", str(area)], check=True
    )
    for rel, src in spec.get("prefill", {}).items():
        dst = area / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        if Path(src).is_dir():
            shutil.copytree(src, dst)
        else:
            shutil.copy(src, dst)
    if spec["mode"] == "full":
        fd = os.open(area / "filler", os.O_WRONLY | os.O_CREAT)
        try:
            while os.write(fd, b"\0" * 4096):
                pass
        except OSError:
            pass
        os.close(fd)
    else:
        subprocess.run(["mount", "-o", "remount,ro", str(area)], check=True)
    before = tree(area)
    r = subprocess.run(spec["argv"], capture_output=True, text=True, env=ENV, timeout=300)
    print(
        json.dumps(
            {
                "rc": r.returncode,
                "out": r.stdout,
                "err": r.stderr,
                "same": tree(area) == before,
                "after": sorted(tree(area)),
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
