"""Simulation: testbench helpers and pin-level testbenches in Python (:mod:`.testbench`), gateware
emulators of the parts around the core (:mod:`.emulators`) and the harnesses that attach them
(:mod:`.harness`), the CXXRTL backend (:mod:`.cxxrtl`), the closed loop with the gateware in it
(:mod:`.closedloop`, whose core is compiled for a short contact run by :mod:`.training`), the fast
closed loop with the models in it (:mod:`.fastloop`), and a host transport into a simulated core
(:mod:`.transport`)."""
