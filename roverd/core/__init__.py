"""The pure core of roverd: vision, regions, net, evolution, cases, modes, protocols; no I/O."""
