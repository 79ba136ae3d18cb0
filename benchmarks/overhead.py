"""The intuition loss's overhead per sample against per-sample pgmpy queries: a thin wrapper
of ``python -m shire_dsl.bench.overhead`` (shipped in the package, so that ``shire bench``
finds it after a plain install); see that module for what is measured."""

import sys

from shire_dsl.bench.overhead import main

if __name__ == "__main__":
    sys.exit(main())
