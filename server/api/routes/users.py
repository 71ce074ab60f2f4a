"""Accounts (admin only)."""

from __future__ import annotations

from fastapi import APIRouter, status

from server.api.deps import AdminUser, SessionDep, actor_of
from server.api.schemas import UserCreate, UserPublic
from server.services import accounts

router = APIRouter(prefix="/api/users", tags=["users"])


@router.get("", response_model=list[UserPublic])
def list_users(user: AdminUser, db: SessionDep) -> list[UserPublic]:
    return [UserPublic.model_validate(u) for u in accounts.list_users(db)]


@router.post("", response_model=UserPublic, status_code=status.HTTP_201_CREATED)
def create_user(body: UserCreate, user: AdminUser, db: SessionDep) -> UserPublic:
    created = accounts.create_user(db, username=body.username, role=body.role, password=body.password, actor=actor_of(user))
    return UserPublic.model_validate(created)
