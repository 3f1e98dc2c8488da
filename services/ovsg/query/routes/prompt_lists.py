"""/v1/prompt-lists: named label lists that scene params (``entropy_prompts``, ``label_prompts``)
and /label name as ``"@name"``. Built-in lists come from ``ovsg.common.prompts``; registered ones
live in the store, per tenant, so every query and selection process of a deployment sees them and
a tenant sees only its own (and the built-in ones)."""

from __future__ import annotations

from fastapi import APIRouter, Response

from ...common import keys
from ...common.errors import Conflict, NotFound
from ...common.limits import check_labels
from ...common.prompts import named_prompt_list, prompt_list_names, resolve_prompts
from ..deps import CallerDep, Context
from ..models import PromptList, PromptListIn, PromptListNames

router = APIRouter(prefix="/v1/prompt-lists", tags=["prompt lists"])


@router.post("", status_code=201, response_model=PromptList)
def create_prompt_list(body: PromptListIn, response: Response, ctx: Context, caller: CallerDep) -> PromptList:
    """Register a list of the caller's tenant under a new name (409 if the name is taken, built-in
    names included)."""
    name = keys.check_prompt_list_name(body.name)
    if name in prompt_list_names():
        raise Conflict(f"@{name} is a built-in prompt list")
    labels = check_labels(resolve_prompts(body.labels, ctx.store.prompt_lookup(caller.tenant)))
    if not ctx.store.create_prompt_list(name, labels, caller.tenant):
        raise Conflict(f"prompt list @{name} already exists; delete it first to replace it")
    response.headers["Location"] = f"/v1/prompt-lists/{name}"
    return PromptList(name=name, builtin=False, labels=labels)


@router.get("", response_model=PromptListNames)
def list_prompt_lists(ctx: Context, caller: CallerDep) -> PromptListNames:
    """Names of the built-in and the tenant's registered lists (without the '@')."""
    registered = ctx.store.list_prompt_lists(caller.tenant)
    return PromptListNames(builtin=prompt_list_names(), registered=registered)


@router.get("/{name}", response_model=PromptList)
def get_prompt_list(name: str, ctx: Context, caller: CallerDep) -> PromptList:
    if name in prompt_list_names():
        return PromptList(name=name, builtin=True, labels=named_prompt_list(name))
    labels = ctx.store.get_prompt_list(keys.check_prompt_list_name(name), caller.tenant)
    if labels is None:
        raise NotFound(f"no prompt list @{name}")
    return PromptList(name=name, builtin=False, labels=labels)


@router.delete("/{name}", status_code=204)
def delete_prompt_list(name: str, ctx: Context, caller: CallerDep) -> Response:
    """Remove a registered list (scenes already built with it keep their labels)."""
    if name in prompt_list_names():
        raise Conflict(f"@{name} is a built-in prompt list and cannot be deleted")
    if not ctx.store.delete_prompt_list(keys.check_prompt_list_name(name), caller.tenant):
        raise NotFound(f"no prompt list @{name}")
    return Response(status_code=204)
