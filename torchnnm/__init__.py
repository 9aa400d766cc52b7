"""torchnnm: nonlinear normal modes of structures by shooting and pseudo-arclength continuation."""
