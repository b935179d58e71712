"""What the filter costs next to the simulation it protects, measured (``bench``, ``cerg-gym bench``)."""
