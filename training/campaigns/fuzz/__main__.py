"""``python -m cerg_gym.training.campaigns.fuzz``: the fuzz campaign's command line."""

from cerg_gym.training.campaigns.fuzz import main

raise SystemExit(main())
