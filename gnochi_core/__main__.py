import sys

from gnochi_core.cli.main import main

sys.exit(main())
