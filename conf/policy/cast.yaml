# CAST (model §15): NATS's belief and Thompson sample, then mctx's Gumbel MuZero tree
# search over the agent's next actions (cast.simulations, cast.depth), each step's
# reward the error it removes minus reward.cost x its task duration.
name: cast
