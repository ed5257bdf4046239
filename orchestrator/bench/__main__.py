import sys

from orchestrator.bench.table import child_main

sys.exit(child_main(sys.argv[1:]))
