import sys

from qcm_jax.cli import main

sys.exit(main())
