mapping:
  voxel_size: 0.05
vio:
  frontend:
    max_features: 200
