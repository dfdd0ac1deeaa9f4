"""One exception tree on both sides of the wire: every error the server maps to a
status comes back from the client as the same exception, with the server's reason."""

from __future__ import annotations

import pytest
from mrpca.core.errors import CorruptInput, InvalidParameters, MRPCAError, UnsupportedFormat
from mrpca.service.errors import (
    ERRORS,
    AuthError,
    JobFailed,
    NotFound,
    ResultNotReady,
    ServerUnavailable,
    ServiceError,
    error_from_problem,
    problem_of,
)


@pytest.mark.parametrize("kind", ERRORS, ids=lambda k: k.error.__name__)
def test_every_error_kind_round_trips_through_its_problem_document(kind):
    doc = problem_of(kind.error("the reason, with  extra\nspace"))
    assert doc == {"type": kind.type, "title": kind.title, "status": kind.status,
                   "detail": "the reason, with extra space"}
    back = error_from_problem(doc["status"], doc)
    assert type(back) is kind.error and str(back) == "the reason, with extra space"


def test_statuses_follow_the_table():
    assert problem_of(InvalidParameters("k"))["status"] == 422
    assert problem_of(CorruptInput("x"))["status"] == 422
    assert problem_of(UnsupportedFormat("x"))["status"] == 415
    assert problem_of(AuthError("x"))["status"] == 401
    assert problem_of(ResultNotReady("x"))["status"] == 404
    assert problem_of(JobFailed("x"))["status"] == 409

    class Unlisted(MRPCAError):
        pass

    assert problem_of(Unlisted("odd"))["status"] == 422


def test_an_unknown_type_falls_back_to_the_status():
    e = error_from_problem(404, {"type": "urn:other", "detail": "gone"})
    assert type(e) is NotFound and str(e) == "gone"
    assert type(error_from_problem(401, None)) is AuthError
    e = error_from_problem(418, {"title": "teapot"})
    assert type(e) is ServiceError and "418" in str(e) and "teapot" in str(e)
    e = error_from_problem(502, {})
    assert type(e) is ServerUnavailable


def test_every_service_error_is_an_mrpca_error_with_its_own_exit_code():
    for k in ERRORS:
        assert issubclass(k.error, MRPCAError)
    assert len({AuthError.exit_code, NotFound.exit_code, JobFailed.exit_code,
                ServerUnavailable.exit_code, InvalidParameters.exit_code}) == 5
