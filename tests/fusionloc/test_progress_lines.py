"""fusionloc's long commands in a log (stderr not a terminal): plain lines through the shared
progress helper (simloc.format.progress), never tqdm's carriage-return redraws."""

import warnings

from fusionloc.commands.cli import main
from fusionloc.data.testing import write_box_dataset
from simloc.format.progress import MODE_ENV
from tests.fusionloc.conftest import TINY


def test_train_and_eval_into_a_log_have_no_carriage_returns(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv(MODE_ENV, raising=False)
    data = write_box_dataset(tmp_path / "box", frames=12, seed=1)
    with_progress = [o for o in TINY if o != "--no-progress"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["train", "--data", str(data), "--model", "pointnet_pose", "--epochs", "2", "--out",
                     str(tmp_path / "run"), *with_progress]) == 0
        assert main(["eval", "--data", str(data), "--checkpoint", str(tmp_path / "run" / "best.pt"),
                     "--out", str(tmp_path / "ev"), "--workers", "0"]) == 0
    captured = capsys.readouterr()
    text = captured.err + captured.out
    assert "\r" not in text and "\x1b[" not in text
    epochs = [line for line in captured.out.splitlines() if line.startswith("pointnet_pose epoch ")]
    assert [line.split(":")[0] for line in epochs] == [f"pointnet_pose epoch {e}/2" for e in (1, 2)]
    # inner loops (a second's epoch, the evaluation batches) add at most a line per tenth each
    assert len(text.splitlines()) <= 2 * 11 + 11 + 20, text
