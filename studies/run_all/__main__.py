"""A stage process of :class:`~studies.run_all.runners.SubprocessRunner`:
``python -m studies.run_all ARGV`` runs ``plantsim ARGV``."""

import sys

from studies.run_all.runners import stage_main

if __name__ == "__main__":
    raise SystemExit(stage_main(sys.argv[1:]))
