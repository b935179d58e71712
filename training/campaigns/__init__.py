"""Safety campaigns against the filter: adversarial policies drawn at random (``fuzz``, ``cerg-gym fuzz``),
an optimizing adversary (``attack``, ``cerg-gym attack``: CMA-ES over reference programs), and a plant that
differs from the governor's model (``mismatch``, ``cerg-gym mismatch``)."""
