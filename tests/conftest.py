import hashlib
import os
import shutil
import zlib  # noqa: F401  (before anything imports pycolmap; see src/cmapsfm/__init__.py)
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "data" / "samples" / "images"
DATASETS = ROOT.parent / "shared" / "datasets"


def digest_tree(folder: Path) -> dict[str, str]:
    """sha256 of every file below ``folder`` (the 'input unchanged' check)."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def examples(ci: int, soak: int) -> int:
    """Cases a generated test runs: ``ci`` in the suite, ``soak`` with ``CMAPSFM_SOAK=1`` (the
    soak profile: 1,000 generated corruptions in all, in ``test_corrupted_*_fuzzed.py``)."""
    return soak if os.environ.get("CMAPSFM_SOAK") == "1" else ci


def copy_samples(dst: Path, count: int = 4) -> Path:
    """The first ``count`` sample frames copied into the new folder ``dst``."""
    dst.mkdir()
    for src in sorted(SAMPLES.glob("*.jpg"))[:count]:
        shutil.copy2(src, dst / src.name)
    return dst


@pytest.fixture
def sample_images(tmp_path: Path) -> Path:
    """A private copy of the first 4 sample frames (fast end-to-end runs)."""
    return copy_samples(tmp_path / "images")


def dataset(name: str) -> Path:
    """A shared dataset's images folder, or skip the test with a message."""
    path = DATASETS / name / "images"
    if not path.is_dir():
        pytest.skip(f"dataset {name} not found at {path}")
    return path


CHROMIUM, CHROMEDRIVER = Path("/usr/bin/chromium"), Path("/usr/bin/chromedriver")


def headless_chromium():
    """Debian's headless Chromium through chromedriver (WebGL in software); skips where it is
    not installed, fails in CI, which must install it."""
    if not (CHROMIUM.exists() and CHROMEDRIVER.exists()):
        if os.environ.get("CI"):
            pytest.fail("CI must install chromium and chromium-driver (.ci/run does)")
        pytest.skip("Debian's chromium and chromium-driver are not installed")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1300,900",
                "--disable-dev-shm-usage", "--enable-unsafe-swiftshader"):  # WebGL in software
        opts.add_argument(arg)
    opts.binary_location = str(CHROMIUM)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=opts)
