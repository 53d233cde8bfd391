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
# The ontology of the ids in labels/*.label and the remap to `ontology`: SemanticKITTI's 34
# raw ids (configs/ontologies/semantic_kitti.yaml; 0 unlabeled is unlabelled, 255 is
# moving-motorcyclist) and their remap to offroad6 (configs/remaps/semantic_kitti.yaml, each
# choice stated there). For another dataset in this layout name its own pair (names of
# configs/ or paths; a path is copied into the log), e.g. RELLIS-3D scans re-packed in this
# layout: {ontology: rellis_lidar, remap: rellis_lidar}. Without this entry a sequence with
# labels is refused (ids of an unknown ontology would be read wrongly).
lidar_labels: {ontology: semantic_kitti, remap: semantic_kitti}
