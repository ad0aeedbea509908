# A teaching session after one more offered view of the taught object.
std_msgs/Header header
string session_id
# The detection followed across frames.
string detection_id
string category
string instance
# capturing, training, plateaued, committed or aborted.
string state
uint32 captured
uint32 selected
# False once the session has seen enough: the tutor (or the node, with auto_commit) commits.
bool capture_more
# plateau or max_views once stopped.
string stop
# The node committed the session after this view.
bool committed
# Views stored by the commit.
uint32 stored
