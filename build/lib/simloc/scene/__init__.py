"""Scene building: scene files (`spec`), shape templates, procedural textures, mesh import and
the merged, vertex-coloured geometry the renderer draws (`build`); the shipped scene `library`."""
