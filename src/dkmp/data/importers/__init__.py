"""Importers of demonstrations recorded in other formats into the dkmp dataset format.

:mod:`dkmp.data.importers.rosbag` reads ROS 2 bags (sqlite3 or mcap storage) with the pure-Python
``rosbags`` library, the optional extra ``dkmp[bags]``; ``dkmp import-bag`` is its command
(:mod:`dkmp.cli.import_bag`). Nothing here imports ``rosbags`` until a bag is read, so
``import dkmp`` stays light.

One job per module:

* :mod:`~dkmp.data.importers.topicmap` -- the topic map (TOML): parsing and validation;
* :mod:`~dkmp.data.importers.labels` -- the per-demonstration labels sidecar (class, landmarks);
* :mod:`~dkmp.data.importers.tf` -- a transform buffer for ``/tf`` and ``/tf_static``;
* :mod:`~dkmp.data.importers.streams` -- stamp checks (order, clock jumps, gaps) and resampling;
* :mod:`~dkmp.data.importers.segments` -- where demonstrations start and stop;
* :mod:`~dkmp.data.importers.messages` -- ROS messages (poses, wrenches, images, clouds) to arrays;
* :mod:`~dkmp.data.importers.rosbag` -- reading a bag into a :class:`~dkmp.data.DemonstrationSet`.
"""
