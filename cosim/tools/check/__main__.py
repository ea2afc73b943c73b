"""``python -m cosim.tools.check FMU...`` checks FMUs; ``--child FMU`` is the child process of the dynamic checks."""
import sys

from .dynamic import child_main
from .report import check_fmus

if len(sys.argv) == 3 and sys.argv[1] == "--child":
    child_main(sys.argv[2])
else:
    sys.exit(min(255, len(check_fmus(sys.argv[1:]))))
