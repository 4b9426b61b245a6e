"""Airflow DAG running the curation nightly job (Airflow 2.x).

Copy into the DAGs folder and set the `curation_lake` and `curation_home` Airflow Variables.
The job is idempotent and takes a lock, so retries and overlapping schedules are safe: exit code 3
(nothing new) is skipped, 4 (another run holds the lock) is retried.
"""

from __future__ import annotations

import datetime as dt

from airflow import DAG
from airflow.exceptions import AirflowSkipException
from airflow.models import Variable
from airflow.operators.python import PythonOperator


def _nightly(ds: str, **_: object) -> None:
    import subprocess

    home = Variable.get("curation_home", "/opt/curation")
    lake = Variable.get("curation_lake")
    r = subprocess.run(
        [f"{home}/.venv/bin/curation", "nightly", "--lake", lake, "--config", f"{home}/jobs/nightly.toml",
         "--json", "-q"],
        capture_output=True, text=True, check=False,
    )
    print(r.stdout)
    print(r.stderr)
    if r.returncode == 3:
        raise AirflowSkipException("nothing new")
    if r.returncode != 0:
        raise RuntimeError(f"curation nightly exited {r.returncode}: {r.stderr.strip()}")


with DAG(
    dag_id="curation_nightly",
    schedule="30 2 * * *",
    start_date=dt.datetime(2024, 1, 1),
    catchup=False,
    max_active_runs=1,
    default_args={"retries": 2, "retry_delay": dt.timedelta(minutes=20)},
    tags=["curation"],
) as dag:
    PythonOperator(task_id="nightly", python_callable=_nightly)
