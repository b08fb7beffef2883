"""MCAP recording as rosbag2 jazzy writes it, without rosbag2: the writer
(:mod:`.writer`), the bag files (:mod:`.bagfile`: writing, reading, recovery),
the recorder node (:mod:`.recorder`) and the ``mml-bag`` tool (:mod:`.bag`)."""
