# The fused belief of an observation session after one more view of the observed object.
std_msgs/Header header
string session_id
# The detection followed across frames.
string detection_id
uint32 views
string category
# Fused probability of `category`.
float64 confidence
string instance
float64 instance_confidence
# The object belongs to no learned category.
bool unknown
# The object is none of the learned instances.
bool new_instance
# Fused category entropy, nats.
float64 entropy
# The stopping rule says enough evidence has been gathered (the session is then closed).
bool done
# confidence, entropy or max_views once done.
string stop_reason
# Where to look next, when the views came with viewpoints.
bool has_next_view
Viewpoint next_view
