"""The pure formation core: mission schema, graph, law, observer, trajectories, frames,
metrics and the jit switch. No I/O, no clock; imports nothing of the layers above it."""
