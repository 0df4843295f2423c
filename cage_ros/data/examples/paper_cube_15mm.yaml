# The paper's case: the symmetric eight-fingered hand at 50/40/40/40 degrees and a
# 0.015 m cube at the hand's centre.  Expected: ESCAPES (face-on it slips between two vertical second links, 0.0166 m apart).
hand: paper
object: {type: box, dimensions: [0.015, 0.015, 0.015]}
pose: {position: [0.0, 0.0, 0.015], orientation: [0.0, 0.0, 0.0, 1.0]}
grid: {voxel_size: 0.001, box_size: 0.1, orientations: 576}
