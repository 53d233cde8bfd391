# RELLIS-3D (Jiang et al. 2021) calibration that is not in the release's data files.
# The Basler camera's lens distortion (OpenCV k1, k2, p1, p2, k3) as the RELLIS-3D tools use
# it when projecting LiDAR into the image; camera_info.txt gives only fx fy cx cy.
camera: pylon_camera_node
lidar: os1_cloud_node
dist: [-0.134313, -0.025905, 0.002181, 0.00084, 0.0]
# transforms.yaml holds the camera's pose in the LiDAR frame (the tools invert it to project).
transform_key: os1_cloud_node-pylon_camera_node
ontology: offroad6
remap: rellis   # for --labels-as-semantics: RELLIS ids -> offroad6, ignore -> NaN
# The ids of os1_cloud_node_semantickitti_label_id/*.label (copied to lidar_labels/): the
# RELLIS-3D LiDAR ontology (0 void unlabelled) and its remap to `ontology`, which makes the
# choices of the image remap `rellis` (configs/remaps/rellis_lidar.yaml).
lidar_labels: {ontology: rellis_lidar, remap: rellis_lidar}
