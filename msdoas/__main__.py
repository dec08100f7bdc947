import sys

from msdoas.cli import main

sys.exit(main())
