import sys

from smz_rover.cli import main

sys.exit(main())
