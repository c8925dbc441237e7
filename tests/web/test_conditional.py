"""Pre-rendered leaderboard responses: gzip negotiation, ETags and 304s over a real server, and the
catalog revision the cache is validated against."""

from __future__ import annotations

import gzip

from conftest import SCENARIO

from wavebench.pipeline.catalog import Catalog
from wavebench.web.cache import Rendered
from wavebench.web.conditional import accepts_gzip, etag_matches
from wavebench.web.paths import API_PREFIX

BOARD = f"{API_PREFIX}/leaderboard/{SCENARIO}"


def _auth(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def test_accept_encoding_parsing():
    assert accepts_gzip("gzip, deflate, br")
    assert accepts_gzip("br;q=1.0, GZIP;q=0.5")
    assert accepts_gzip("*")
    assert not accepts_gzip("")
    assert not accepts_gzip("identity")
    assert not accepts_gzip("gzip;q=0, deflate")
    assert not accepts_gzip("*, gzip;q=0")
    assert not accepts_gzip("gzip;q=zero")


def test_if_none_match_parsing():
    tags = ('"abc"', '"abc-gz"')
    assert etag_matches('"abc"', tags) and etag_matches('W/"abc-gz"', tags)
    assert etag_matches('"x", "abc"', tags) and etag_matches("*", tags)
    assert not etag_matches("", tags) and not etag_matches('"abcd"', tags)


def test_rendered_tags_follow_the_content():
    a, b = Rendered.of(b'{"rows": []}'), Rendered.of(b'{"rows": [1]}')
    assert gzip.decompress(a.gzipped) == a.body
    assert a.etag == Rendered.of(a.body).etag and a.etag != b.etag
    assert a.etag.startswith('"') and a.gzip_etag != a.etag


def test_catalog_revision_sees_its_own_and_other_connections_writes(tmp_path):
    path = tmp_path / "catalog.sqlite"
    ours = Catalog(path, energy_version="e1", query_version="q1")
    theirs = Catalog(path, energy_version="e1", query_version="q1")  # a worker process's connection
    try:
        before_ours, before_theirs = ours.revision(), theirs.revision()
        assert ours.revision() == before_ours  # reading does not change it
        ours.set_baseline(SCENARIO, "r1")
        assert ours.revision() != before_ours
        assert theirs.revision() != before_theirs
        middle = theirs.revision()
        theirs.set_baseline(SCENARIO, None)
        assert theirs.revision() != middle
    finally:
        ours.close()
        theirs.close()


def _doc(run_id: str, status: str, scenario: str = SCENARIO) -> dict:
    return {"run_id": run_id, "scenario_id": scenario, "status": status, "created_at": "2026-01-01T00:00:00",
            "updated_at": "2026-01-01T00:00:00", "energy_version": "e1", "query_version": "q1"}


def test_the_ranking_revision_moves_with_what_the_leaderboard_ranks_and_only_that(tmp_path):
    # Why: every status write of an upload (queued, processing) re-rendered the leaderboard; in a
    # burst of uploads each reader queued behind those renders.
    path = tmp_path / "catalog.sqlite"
    ours = Catalog(path, energy_version="e1", query_version="q1")
    theirs = Catalog(path, energy_version="e1", query_version="q1")  # a worker process's connection
    try:
        seen = [ours.ranking_revision(SCENARIO)]

        def moved() -> bool:
            seen.append(ours.ranking_revision(SCENARIO))
            return seen[-1] != seen[-2]

        theirs.upsert(_doc("r1", "queued"), {}, None, None, None)
        assert not moved()
        theirs.upsert(_doc("r1", "processing"), {}, None, None, None)
        assert not moved()
        theirs.upsert(_doc("r2", "rejected"), {}, None, None, None)
        assert not moved()
        theirs.upsert(_doc("r1", "done"), {}, {"n": 1}, [{"distribution_id": "fleet-mix-v1", "run_id": "r1"}], None)
        assert moved()
        theirs.upsert(_doc("other", "done", scenario="ring-22-v1"), {}, {"n": 1}, [], None)
        assert not moved()  # another scenario's leaderboard
        ours.set_baseline(SCENARIO, "r1")
        assert moved()
        theirs.upsert(_doc("r1", "processing"), {}, None, None, None)  # re-processing takes it off
        assert moved()
        theirs.delete("r2")  # a rejected run
        assert not moved()
        theirs.delete("r1")
        assert moved()
    finally:
        ours.close()
        theirs.close()


def test_leaderboard_json_is_gzipped_tagged_and_revalidated(client):
    zipped = client.get(BOARD, headers={"Accept-Encoding": "gzip"})
    plain = client.get(BOARD, headers={"Accept-Encoding": "identity"})
    assert zipped.status_code == plain.status_code == 200
    assert zipped.headers["content-encoding"] == "gzip" and "content-encoding" not in plain.headers
    assert zipped.json() == plain.json() and zipped.json()["rows"]
    assert int(zipped.headers["content-length"]) < len(plain.content)
    assert zipped.headers["cache-control"] == plain.headers["cache-control"] == "no-cache"
    assert zipped.headers["vary"] == "Accept-Encoding"
    etag, plain_etag = zipped.headers["etag"], plain.headers["etag"]
    assert etag != plain_etag

    again = client.get(BOARD, headers={"Accept-Encoding": "gzip", "If-None-Match": etag})
    assert again.status_code == 304 and again.content == b"" and again.headers["etag"] == etag
    other = client.get(BOARD, headers={"Accept-Encoding": "identity", "If-None-Match": etag})
    assert other.status_code == 304 and other.headers["etag"] == plain_etag
    stale = client.get(BOARD, headers={"If-None-Match": '"not-it"'})
    assert stale.status_code == 200 and stale.json() == plain.json()
    # another distribution is another body with another tag
    mix = client.get(BOARD, params={"distribution": "all-rav4-2019"}, headers={"If-None-Match": plain_etag})
    assert mix.status_code == 200 and mix.headers["etag"] != plain_etag


def test_a_new_run_changes_the_etag_and_deleting_it_restores_it(client, server, pipeline):
    before = client.get(BOARD)
    path = server.seeded.files / "upload.csv"
    with path.open("rb") as fh:
        response = client.post(f"{API_PREFIX}/runs", headers=_auth(server.submit_token),
                               files={"file": ("upload.csv", fh, "text/csv")},
                               data={"scenario_id": SCENARIO, "controller": "idm", "penetration": "0.02"})
    assert response.status_code == 202, response.text
    run_id = response.json()["run_id"]
    assert pipeline.wait_until_processed(run_id, timeout_s=120).status == "done"

    after = client.get(BOARD, headers={"If-None-Match": before.headers["etag"]})
    assert after.status_code == 200 and after.headers["etag"] != before.headers["etag"]
    assert run_id in {r["run_id"] for r in after.json()["rows"]}

    assert client.delete(f"{API_PREFIX}/runs/{run_id}", headers=_auth(server.admin_token)).status_code == 204
    restored = client.get(BOARD, headers={"If-None-Match": before.headers["etag"]})
    assert restored.status_code == 304 and restored.headers["etag"] == before.headers["etag"]


def test_leaderboard_page_is_tagged_and_unknown_distributions_still_render(client):
    page = client.get(f"/leaderboard/{SCENARIO}", headers={"Accept-Encoding": "gzip"})
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert page.headers["content-encoding"] == "gzip" and f"{API_PREFIX}/leaderboard/{SCENARIO}" in page.text
    again = client.get(f"/leaderboard/{SCENARIO}", headers={"If-None-Match": page.headers["etag"]})
    assert again.status_code == 304
    mix = client.get(f"/leaderboard/{SCENARIO}", params={"distribution": "all-rav4-2019"})
    assert mix.status_code == 200 and mix.headers["etag"] != page.headers["etag"]
    assert 'value="all-rav4-2019" selected' in mix.text
    odd = client.get(f"/leaderboard/{SCENARIO}", params={"distribution": "<b>nope</b>"})
    assert odd.status_code == 200 and "etag" not in odd.headers and "<b>nope</b>" not in odd.text
