import sys

from shire_dsl.cli import main

sys.exit(main())
