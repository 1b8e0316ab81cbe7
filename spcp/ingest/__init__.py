"""From a capture to the dataset (Sec. 2.3-2.4, Eq. 7-13): point clouds
(:mod:`~spcp.ingest.clouds`) and their normals (:mod:`~spcp.ingest.normals`), the
``spcp-capture/1`` folder (:mod:`~spcp.ingest.capture`), the spray calibrations
(:mod:`~spcp.ingest.coverage`, step b; :mod:`~spcp.ingest.profile`, the spray profile), the
paints (:mod:`~spcp.ingest.palette`) and the dataset (:mod:`~spcp.ingest.dataset`, with the
names the models read in :mod:`~spcp.ingest.schema`).

This ``__init__`` imports nothing, so the models can read :mod:`~spcp.ingest.schema` and
:mod:`~spcp.ingest.palette` without the point-cloud stack.
"""
