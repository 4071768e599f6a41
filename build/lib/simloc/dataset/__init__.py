"""Writing and inspecting datasets on disk: per-frame files (`writer`), degrading a rendered
dataset with another sensor model (`degrade`) and summaries (`info`)."""
