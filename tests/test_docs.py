"""The docs' result tables are the JSON's: `docs/tables.py --check` finds none stale."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_docs_tables_match_their_json():
    r = subprocess.run([sys.executable, str(ROOT / "docs" / "tables.py"), "--check"],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr


def test_a_changed_number_is_caught(tmp_path, monkeypatch):
    sys.path.insert(0, str(ROOT / "docs"))
    try:
        import tables
    finally:
        sys.path.pop(0)
    page = (ROOT / "docs" / "notes" / "fitting-log.md").read_text()
    edited = page.replace("| exact | landmarks | 1.94", "| exact | landmarks | 1.99", 1)
    assert edited != page
    assert tables.regenerate(edited, "notes/fitting-log.md") == page
