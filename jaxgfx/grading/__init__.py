"""The course autograder: exercise modules checked against references the library generated.

Students implement ``exercises/NN_topic.py``; :func:`grade` runs every test of the public set
(and an instructor's hidden set) in worker processes with time and memory limits, compares the
outputs here against float64 references, and reports per test what was expected and what came.
See docs/student-guide.md and docs/instructor-guide.md.
"""

from ._grade import grade as grade
from ._grade import select_tests as select_tests
from ._runner import GradeResult as GradeResult
from ._runner import TestResult as TestResult
from .batch import grade_batch as grade_batch
from .gradescope import build_bundle as build_bundle
from .references import ReferenceError as ReferenceError
from .references import TestSpec as TestSpec
from .references import build_references as build_references
from .references import load_tests as load_tests
from .references import public_dir as public_dir
from .references import verify_references as verify_references
from .report import format_table as format_table
from .report import results_json as results_json
from .report import write_csv as write_csv
from .report import write_results_json as write_results_json
from .stubs import make_stub as make_stub
from .stubs import write_stubs as write_stubs

__all__ = [
    "grade", "select_tests", "GradeResult", "TestResult", "grade_batch", "build_bundle", "ReferenceError",
    "TestSpec", "build_references", "load_tests", "public_dir", "verify_references", "format_table",
    "results_json", "write_csv", "write_results_json", "make_stub", "write_stubs",
]
