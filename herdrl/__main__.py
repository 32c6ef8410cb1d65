import sys

from herdrl.cli import main

sys.exit(main())
