"""One agent of the swarm: the modules of the paper's Fig. 2, wired in agent.py."""
