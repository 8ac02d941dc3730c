"""Recording and watching: Zenoh frames, states and commands as Foxglove channels (``foxglove``),
to MCAP (``writer``) and back (``reader``), or live over Foxglove's WebSocket (``live``)."""
