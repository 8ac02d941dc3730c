"""Recording: Zenoh frames, states and commands to MCAP (``writer``) and back (``reader``)."""
