"""Re-record the committed twin bag ``test/data/twin_example2`` (after a change of the
controllers or of config/twin.yaml that the regression test in test/bags/ rightly reports).

    .venv/bin/python test/data/record_twin_bag.py

Flies Example 2 with the graph against the twin (``aerial-manip-bringup --fly``), then keeps
the flight's topics from 1.5 s before the mission start to 12 s after it (take-off and the
start of the C path), without the RViz markers, zstd-compressed: about 1.3 MB.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from aerial_manip_ros.bags.bagio import bag_topics, read_bag, trim_bag

HERE = Path(__file__).resolve().parent
DST = HERE / "twin_example2"
BEFORE_S, AFTER_S = 1.5, 12.0


def main() -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "flight"
        subprocess.run([sys.executable, "-m", "aerial_manip_ros.nodes.bringup", "--fly",
                        "--duration", str(AFTER_S + 2.0), "--no-figures", "--out", str(out)],
                       check=True)
        src = out / "bag"
        start = next(iter(read_bag(src, ["/mission/start"], require=["/mission/start"])))
        t0_ns = start.msg.stamp.sec * 10**9 + start.msg.stamp.nanosec
        topics = [t for t in bag_topics(src) if t != "/markers"]
        if DST.exists():
            shutil.rmtree(DST)
        counts = trim_bag(src, DST, topics, t0_ns - int(BEFORE_S * 1e9),
                          t0_ns + int(AFTER_S * 1e9))
    size = sum(f.stat().st_size for f in DST.iterdir())
    print(f"{DST}: {sum(counts.values())} messages, {size / 1e6:.2f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
