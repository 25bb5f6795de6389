"""The ROS 2 adapter at the pipeline's edge (docs/design.md, "ROS 2 bags"): rosbag2 in, walk logs out, and back.

- :mod:`.config`: the frozen configs of ``import-ros2`` and ``export-ros2`` (no ROS library imported);
- :mod:`.bag`: opening a rosbag2 (directory or ``.mcap``) with ``rosbags``, and the bad-input checks;
- :mod:`.tf`: the transform tree (``/tf_static`` chains, ``/tf`` or ``nav_msgs/Odometry`` poses interpolated in time);
- :mod:`.stream`: one read of a bag's MCAP files, hashed as it is read (the recipe's sha256);
- :mod:`.images`: ``sensor_msgs`` images to arrays (colour, depth along the optical axis), resized;
- :mod:`.import_bag`: a bag -> one walk log in the topic contract;
- :mod:`.export_bag`: a walk log -> a rosbag2 directory of standard messages.

``rosbags`` is the optional extra ``.[ros2]``; :func:`.bag.rosbags` imports it or says how to install it.
"""
