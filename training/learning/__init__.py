"""Learning with the filter: SB3 training (``train``) with its safety callbacks (``callbacks``) and the
cost-constrained baselines (``lagrangian``); evaluation of a scripted policy or a trained model
(``evaluate``) over the episode runner (``episodes``); the RL benchmark: a grid of training runs on Ray
(``sweep``, ``cerg-gym sweep``) and its table over seeds (``benchmark``, ``cerg-gym benchmark``)."""
