# The answer to "does the hand cage the object?" for one hand posture and one object.
# All quantities are in SI units (metres, cubic metres, seconds).

# Possible values of `verdict`.
uint8 UNKNOWN=0       # no answer yet (nothing computed, or the inputs are missing)
uint8 CAGED=1         # the object's free component is bounded: it cannot escape to infinity
uint8 ESCAPES=2       # the object's free component reaches infinity: it can get out
uint8 UNCERTAIN=3     # the discretisation's error bounds allow both answers; refine to decide
uint8 IN_COLLISION=4  # the object's start pose overlaps the hand: there is no free component to test

# frame_id: the hand's base frame; stamp: the stamp of the joint state the verdict was computed for.
std_msgs/Header header

# One of the constants above.
uint8 verdict

# True when the verdict is proved under the discretisation's error bounds (see SOUNDNESS.md):
# CAGED certified = no orientation/voxel rounding can open a way out; ESCAPES certified = the
# escape_path has been checked to be collision-free. False for nominal (uncertified) answers.
bool certified

# Number of connected components of the discretised free space (the unbounded one included),
# over the orientations the verdict's test evaluated: a certified answer may need only some of
# them; the orientation-free ball test counts the components of its own region; 0 when nothing
# was labelled (an ESCAPES proved by one straight translation out of the hand).
uint32 free_components

# Position-space volume (m^3) swept by the object's free component when it is bounded; 0 otherwise.
float64 caged_volume

# Number of orientation samples (unit quaternions, q and -q counted once) used for this verdict.
uint32 orientation_samples

# Edge length (m) of the position voxels used for this verdict.
float64 voxel_size

# A witness motion of the object from its start pose to outside the hand when verdict is ESCAPES
# (poses of the object in header.frame_id, positions in m); empty otherwise.
geometry_msgs/PoseArray escape_path

# Wall-clock time (s) spent computing this verdict.
float64 compute_time

# One human-readable line that explains the verdict.
string detail
