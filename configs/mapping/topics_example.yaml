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
