# `fewshot convert-log kitti SEQ DST --config kitti`: what a SemanticKITTI-style sequence
# folder does not state. Copy this file and edit it for another dataset in that layout.
camera:
  folder: image_2          # image folder of the sequence; its calib.txt row is P<digit>
  # projection: P2         # the calib.txt key, when the folder name does not end in it
  name: image_2            # camera name in the log
  # width: 1241            # optional: checked against the images
  # height: 376
  dist: [0.0, 0.0, 0.0, 0.0, 0.0]   # OpenCV k1 k2 p1 p2 k3 (KITTI images are rectified)
lidar: velodyne            # lidar name in the log
ontology: offroad6         # the map's ontology
start_ns: 0                # stamp of times.txt's 0 s (ns)
# The ontology of the ids in labels/*.label and the remap to `ontology`: needed when the
# sequence has labels/ (left out here on purpose: ids of another ontology would be read
# wrongly, so a sequence with labels and no named ontology is refused). E.g. RELLIS-3D
# scans re-packed in this layout:
# lidar_labels: {ontology: rellis, remap: rellis}
