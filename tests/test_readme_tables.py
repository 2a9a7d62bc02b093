"""The generated tables of README.md and benchmarks/README.md are what the committed result files say
(scripts/readme_tables.py)."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_readme_tables_match_the_result_files():
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "readme_tables.py"), "--check"], cwd=ROOT)
    assert proc.returncode == 0, "README tables are stale: run `python scripts/readme_tables.py`"


def test_every_generated_block_has_a_builder():
    sys.path.insert(0, str(ROOT / "scripts"))
    import re

    import readme_tables

    names = [n for doc in readme_tables.DOCUMENTS for n in re.findall(r"<!-- BEGIN generated:([\w-]+)", doc.read_text())]
    assert names, "no generated blocks in README.md"
    assert set(names) <= set(readme_tables.BUILDERS), set(names) - set(readme_tables.BUILDERS)
