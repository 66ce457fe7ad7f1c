"""`python -m mi_face.cli`: the same as `mi-face`."""

import sys

from . import main

sys.exit(main())
