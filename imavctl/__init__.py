"""imavctl: decentralized quadrotor swarm missions (IMAV 2013 re-implementation)."""

__version__ = "0.1.0"
