"""``python -m cerg_gym.training.campaigns.attack``: the attack's command line."""

from cerg_gym.training.campaigns.attack import main

raise SystemExit(main())
