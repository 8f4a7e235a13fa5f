# Summary of the plan the UMBRELLA planner is currently executing.

Header header
uint32 plan_id              # increases with every (re)plan
string planner              # planner that produced it, e.g. "cp-mcts", "milp"
uint32[] task_ids           # tasks covered by this plan
uint32 subtask_count        # subtasks assigned in the plan
string[] robots             # robots with at least one subtask
float64 alpha               # CVaR level (e.g. 0.05)
float64 cvar_makespan       # CVaR_alpha of the sampled average makespan, seconds
float64 mean_makespan       # mean of the sampled average makespan, seconds
uint32 samples              # number of target samples the plan was scored on
float64 planning_time       # wall-clock time spent planning, seconds
