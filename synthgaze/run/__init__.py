"""A whole run: the generator's settings (``settings``), the output folder (``output``), the
backends that make frames (``backends``: a local process pool, ``local``, or a Ray cluster,
``ray_cluster``) and the run itself (``runner``: resume, aggregate files, summary)."""
