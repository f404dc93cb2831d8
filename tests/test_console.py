"""Console conventions: the pybullet banner filtered without hiding other output, help formatting."""

from __future__ import annotations

import subprocess
import sys


def test_banner_is_dropped_and_other_lines_kept() -> None:
    code = (
        "import os, sys\n"
        "from sb3_egonav.console import PYBULLET_BANNER, drop_c_output_lines\n"
        "with drop_c_output_lines(PYBULLET_BANNER, fd=2):\n"
        "    os.write(2, b'pybullet build time: Jan 29 2025 23:17:20\\n')\n"
        "    os.write(2, b'b3Error: a real problem\\n')\n"
        "    print('from python', file=sys.stderr)\n"
        "print('stdout untouched')\n"
        "from sb3_egonav.sim.world import import_pybullet\n"
        "import_pybullet()\n"
        "import pybullet\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "pybullet build time" not in out.stderr
    assert "b3Error: a real problem" in out.stderr and "from python" in out.stderr
    assert out.stdout.strip() == "stdout untouched"


def test_help_shows_defaults_but_not_none(capsys) -> None:
    from sb3_egonav.console import command_parser

    p = command_parser(prog="x")
    p.add_argument("--seed", type=int, default=0, help="seed")
    p.add_argument("--out", default=None, help="where (default: nowhere)")
    p.add_argument("--flag", action="store_true", help="a flag")
    text = p.format_help()
    assert "seed (default: 0)" in text and "(default: None)" not in text and "(default: False)" not in text
    assert not p.allow_abbrev and "exit status" in text
