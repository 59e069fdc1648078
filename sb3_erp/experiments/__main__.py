import sys

from sb3_erp.experiments.cli import main

sys.exit(main())
