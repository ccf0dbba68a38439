"""Poll helpers, as node_wrangler's `nw_check_*`: an operator is available, or disabled saying why."""

from ..addon import scene
from ..addon.target import kind_of


def check(cls, problem):
    """True when there is no `problem`; else False, with `problem` as the operator's disabled reason."""
    if problem:
        cls.poll_message_set(problem)
        return False
    return True


def mesh_problem(context, ob, what, verb, choose):
    """Why `ob` cannot be the mesh an operator works on, or None: not a mesh (`what` names its role: 'Active
    object'), not in Object Mode (to `verb`), one of the plan's own objects (`choose` says what to pick instead),
    or without faces."""
    if ob.type != "MESH":
        return f"{what} '{ob.name}' is {kind_of(ob)}, not a mesh"
    if context.mode != "OBJECT":
        return f"Switch to Object Mode to {verb}"
    if ob.get(scene.OWNED):
        return f"'{ob.name}' belongs to the plan; {choose}"
    if len(ob.data.polygons) == 0:
        return f"Mesh '{ob.name}' has no faces"
    return None
