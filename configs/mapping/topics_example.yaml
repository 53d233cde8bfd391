# Topics of a ROS 1 / ROS 2 bag for `fewshot convert-log bag BAG... DST --topics THIS.yaml`.
ontology: offroad6          # the classes of the semantics the log will be mapped with
vehicle_frame: base_link    # the frame poses.csv and every extrinsic are given in
tf_static: /tf_static       # sensor extrinsics, looked up from each message's frame_id
pose:
  odometry: /odom           # nav_msgs/Odometry of the vehicle in the world frame
  # or, from /tf: the transforms parent -> vehicle_frame
  # tf: /tf
  # parent: odom
lidars:
  top: {topic: /lidar/top/points}          # sensor_msgs/PointCloud2
  # left: {topic: /lidar/left/points, T_vehicle_lidar: [[1,0,0,0],[0,1,0,0],[0,0,1,1.8],[0,0,0,1]]}
cameras:
  front:
    image: /camera/front/image_raw         # sensor_msgs/Image or CompressedImage
    info: /camera/front/camera_info        # sensor_msgs/CameraInfo (K, plumb_bob D)
# Optional: events, each written to events/<name>.csv (a stamp_ns column) of the log.
# Every message on the topic is an event at its header stamp (the bag's receive time when the
# message has no header); a std_msgs/Bool counts only on its rising edges (data true after
# false, or first message true), so a flag published at a rate gives one event per take-over.
# `fewshot select LOG` reads events/interventions.csv as the `intervention` signal. A named
# topic must be in the bags, so this stays commented out until your bags have it.
# events:
#   interventions: {topic: /autonomy/intervention}   # e.g. std_msgs/Bool "autonomy disengaged"
#   estops: {topic: /estop}                          # any message type
