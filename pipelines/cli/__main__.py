"""`python -m articap.pipelines.cli`: the articap command."""
import sys

from articap.pipelines.cli import main

sys.exit(main())
