"""Pictures (no ROS): episodes like the paper's Figure 1 (render), training curves like
its Figure 2 (curves), grid scenarios like its Figure 6 (grid_pictures)."""
