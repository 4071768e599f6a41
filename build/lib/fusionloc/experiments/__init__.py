"""Experiments that drive both packages: the depth-quality study, the demo and the
train-and-evaluate protocol. The only fusionloc code that may start simloc (as a child
process)."""
