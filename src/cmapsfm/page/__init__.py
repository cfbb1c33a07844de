"""The HTML pages: ``reports/report.html`` (one run, every stage that ran) and
``reports/compare.html`` (the variants side by side).

Each page is one file that works offline: pictures are embedded, drawn with matplotlib and
OpenCV from the workspace's database, models and dense cloud (subsampled for drawing, never
for counting), and the few lines of script only open and close pictures.
"""

from .compare_page import compare_page
from .report_page import PageResult, report_page

__all__ = ["PageResult", "compare_page", "report_page"]
