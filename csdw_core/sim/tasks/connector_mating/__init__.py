"""Connector mating: one connector half in each hand, pushed together until the latch engages."""
