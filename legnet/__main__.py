import sys

from legnet.cli import main

sys.exit(main())
