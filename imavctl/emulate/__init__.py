"""Protocol emulators: simulated drones that speak a real platform's wire protocol on real sockets,
so the real drivers can be flown with no hardware (``imavctl emulate``, the tests).

At the runtime layer: emulators may import ``sim/`` and ``platform/``; only the CLI and the tests
import them.
"""
