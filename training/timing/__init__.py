"""What the filter costs next to the simulation it protects, measured (``cerg-gym bench``).

``bench`` runs the bench on each Panda task and says what every figure is; ``machine`` names the machine,
``ticks`` times the governor's ticks replayed from a recorded episode, ``throughput`` env and training steps
beside their physics, ``batch_scaling`` a batch governor on one and two threads, ``table`` prints it all."""
