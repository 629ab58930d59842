"""What the scene shows: proposing the five landmarks from the point cloud."""
