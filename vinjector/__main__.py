import sys

from vinjector.cli import main

sys.exit(main())
