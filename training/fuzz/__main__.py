"""``python -m cerg_gym.training.fuzz``: the fuzz campaign's command line."""

from cerg_gym.training.fuzz import main

raise SystemExit(main())
