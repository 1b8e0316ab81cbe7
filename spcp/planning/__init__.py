"""Planning a trajectory on predicted color (Sec. 4.5, Eq. 26): the model tabulated over
thickness (:mod:`~spcp.planning.prediction`), the slicing raster and its control path
(:mod:`~spcp.planning.raster`), the objectives (:mod:`~spcp.planning.objective`) and a case
assembled from a workpiece and a target (:mod:`~spcp.planning.case`), NSGA-II
(:mod:`~spcp.planning.optimize`), the target-seeded search (:mod:`~spcp.planning.search`),
a test painting's film scale (:mod:`~spcp.planning.recalibrate`) and the score of a painted
capture (:mod:`~spcp.planning.score`).
"""
