# The paper's case: the symmetric eight-fingered hand at 50/40/40/40 degrees and a
# 0.020 m cube at the hand's centre.  Expected: CAGED (its smallest width, 0.020 m, passes no gap).
hand: paper
object: {type: box, dimensions: [0.020, 0.020, 0.020]}
pose: {position: [0.0, 0.0, 0.015], orientation: [0.0, 0.0, 0.0, 1.0]}
grid: {voxel_size: 0.001, box_size: 0.1, orientations: 576}
