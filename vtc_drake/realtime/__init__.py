"""Real time: playing the loop live, and a device on the network."""
