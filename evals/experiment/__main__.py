"""`python -m evals.experiment`."""

from .cli import main

raise SystemExit(main())
