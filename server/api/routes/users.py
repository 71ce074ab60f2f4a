"""Accounts (admin only)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, status

from server.api.deps import AdminUser, SessionDep, actor_of
from server.api.schemas import PasswordUpdate, TokensRevoked, UserCreate, UserPublic
from server.services import accounts

router = APIRouter(prefix="/api/users", tags=["users"])


@router.get("", response_model=list[UserPublic])
def list_users(user: AdminUser, db: SessionDep) -> list[UserPublic]:
    return [UserPublic.model_validate(u) for u in accounts.list_users(db)]


@router.post("", response_model=UserPublic, status_code=status.HTTP_201_CREATED)
def create_user(body: UserCreate, user: AdminUser, db: SessionDep) -> UserPublic:
    created = accounts.create_user(db, username=body.username, role=body.role, password=body.password, actor=actor_of(user))
    return UserPublic.model_validate(created)


Username = Annotated[str, Path(max_length=64)]


@router.put("/{username}/password", response_model=UserPublic)
def set_password(username: Username, body: PasswordUpdate, user: AdminUser, db: SessionDep) -> UserPublic:
    """Replace the account's password; its login tokens are revoked."""
    changed = accounts.set_password(db, username=username, password=body.password, actor=actor_of(user))
    return UserPublic.model_validate(changed)


@router.post("/{username}/disable", response_model=UserPublic)
def disable(username: Username, user: AdminUser, db: SessionDep) -> UserPublic:
    """The account can no longer log in, and its login tokens are revoked."""
    return UserPublic.model_validate(accounts.set_active(db, username=username, active=False, actor=actor_of(user)))


@router.post("/{username}/enable", response_model=UserPublic)
def enable(username: Username, user: AdminUser, db: SessionDep) -> UserPublic:
    return UserPublic.model_validate(accounts.set_active(db, username=username, active=True, actor=actor_of(user)))


@router.post("/{username}/revoke-tokens", response_model=TokensRevoked)
def revoke_tokens(username: Username, user: AdminUser, db: SessionDep) -> TokensRevoked:
    """Log the account out everywhere."""
    return TokensRevoked(revoked=accounts.revoke_tokens(db, username=username, actor=actor_of(user)))
