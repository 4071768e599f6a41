"""simloc: synthetic RGB-D relocalisation datasets in the Microsoft 7-Scenes layout.

Importing this package imports no OpenGL and no torch: the renderer is loaded only by
`simloc.render.renderer`, inside render workers.
"""

__version__ = "0.1.0"
