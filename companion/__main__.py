import sys

from companion.tools.cli import main

sys.exit(main())
