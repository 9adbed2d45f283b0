import sys

from geomav.cli import main

sys.exit(main())
