"""The sampled-data loop: its equilibria, its linearisation over one period, its ports
and the hands that keep it stable."""
