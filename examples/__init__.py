"""User designs built from pocore's blocks, installed with the package: :mod:`.velocity_brake`
(a velocity-proportional brake on an iCEBreaker) and :mod:`.servo` (a whole 1-axis servo,
composed with ``connect``)."""
