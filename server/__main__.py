"""``python -m server``: run the backend in the foreground (see ``--help``)."""

import sys

from server.main import main

sys.exit(main())
