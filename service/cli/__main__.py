"""``python -m mrpca.service.cli``: the same as the ``mrpca`` command."""

from . import main

raise SystemExit(main())
