"""COLMAP's own log: one file in the workspace, nothing in the system's temp folder."""

import os
import subprocess
import sys
import textwrap

from conftest import ROOT

# An empty database: the incremental mapper logs an error ("Failed to create any sparse
# model") and a run of warnings through glog, as a failed mapping in a run does.
_MAP_NOTHING = textwrap.dedent("""
    import sys
    from pathlib import Path
    from cmapsfm.core.colmap import logs_to, pycolmap
    log, db, images, out = (Path(a) for a in sys.argv[1:])
    logs_to(log)
    pycolmap.Database.open(str(db)).close()
    images.mkdir(); out.mkdir()
    pycolmap.incremental_mapping(db, images, out)
    pycolmap.logging.warning("a warning the log file must hold")
""")


def test_the_log_file_holds_every_severity_and_glog_writes_nothing_to_the_temp_folder(tmp_path):
    temp = tmp_path / "temp"
    temp.mkdir()
    log = tmp_path / "ws" / "logs" / "colmap.log"
    env = {**os.environ, "TMPDIR": str(temp), "TMP": str(temp)}
    env.pop("GOOGLE_LOG_DIR", None)
    done = subprocess.run([sys.executable, "-c", _MAP_NOTHING, str(log), str(tmp_path / "db"),
                           str(tmp_path / "images"), str(tmp_path / "out")],
                          env=env, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert list(temp.iterdir()) == []
    written = "".join(p.read_text() for p in log.parent.glob("colmap-*"))
    assert "Failed to create any sparse model" in written
    assert "a warning the log file must hold" in written
