"""``python -m cerg_gym.training.attack``: the attack's command line."""

from cerg_gym.training.attack import main

raise SystemExit(main())
