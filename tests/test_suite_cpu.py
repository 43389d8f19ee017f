"""`-p benchmarks.suite_cpu`: each test's CPU, its children's included, dearest first."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_plugin_writes_each_tests_cpu_with_its_childrens_dearest_first(tmp_path):
    (tmp_path / "test_two.py").write_text(
        "import subprocess, sys\n"
        "def test_idle():\n    pass\n"
        "def test_a_busy_child():\n"
        "    subprocess.run([sys.executable, '-c', 'sum(range(3_000_000))'], check=True)\n"
    )
    out = tmp_path / "cpu.tsv"
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "benchmarks.suite_cpu", "--suite-cpu-out",
         str(out), "-p", "no:cacheprovider", str(tmp_path / "test_two.py")],
        cwd=ROOT, capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    header, *rows = out.read_text().splitlines()
    assert header.startswith("# ") and header.endswith(" s in all")
    cpu = {node.rsplit("::", 1)[1]: float(s) for s, node in (r.split("\t") for r in rows)}
    assert list(cpu) == ["test_a_busy_child", "test_idle"]  # the dearest first
    assert cpu["test_a_busy_child"] > 0.05 > cpu["test_idle"]
