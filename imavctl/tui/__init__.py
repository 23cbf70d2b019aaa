"""The live terminal view of `imavctl run` (rich): swarm table, summary line, operator keys."""
