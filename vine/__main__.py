import sys

from vine.cli import main

sys.exit(main())
