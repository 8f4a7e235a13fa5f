# One instruction from the UMBRELLA executor to one robot.
# A robot executes its dispatches in order; a new plan_id supersedes older dispatches.

# kind: what the robot is asked to do
uint8 GO_TO=0          # drive/fly to goal (the predicted position of target)
uint8 PERFORM=1        # perform action at target together with group
uint8 WAIT_FOR_GROUP=2 # wait at goal until every robot of group has arrived
uint8 HOLD=3           # stop and hold the current position
uint8 IDLE=4           # nothing to do; return to base or stay

Header header
string robot                # robot this dispatch is addressed to
uint32 plan_id              # plan that produced this dispatch
uint8 kind                  # one of the kind constants above
string target               # target name (empty when not bound to a target)
string action               # action name for PERFORM (empty otherwise)
geometry_msgs/Point goal    # goal position in the scene frame (header.frame_id), metres
string[] group              # robots collaborating on this subtask (this robot included)
uint32 subtask_id           # subtask of the R-poset this dispatch serves
