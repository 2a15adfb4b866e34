"""The Foxglove layout shipped in ffsm_graph/foxglove/ffsm_layout.json (generated here; do not edit it).

    python -m ffsm_graph.foxglove_layout           # rewrite the file
    python -m ffsm_graph.foxglove_layout --check   # exit 1 if it is stale

Panels: a 3D scene (follows ``world``; the arm from ``/robot_description`` + ``/tf``, the simulator's and
the obstacles' markers, the leader's pose and preview, the predicted EE path), and plots of the
tracking error (a user script: |EE - r| from ``/ffsm/ee_pose`` and ``/leader/ground_truth`` of the same
tick), the minimum predicted clearance, the commanded torques, and the CF state (link up, lambda_cf,
predictor). Column indices into ``/nmpc/step_info`` and ``/leader/ground_truth`` come from their label
lists (``ffsm_interfaces.step_info.step_info_labels``, ``topics.GROUND_TRUTH_FIELDS``), so the layout follows
the messages. Works live (``./ffsm run --foxglove``) and on a recorded bag (the recorder writes
``/tf`` and ``/robot_description`` too).
"""
from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from ffsm_graph import share
from ffsm_interfaces import topics as T

__all__ = ['ERROR_TOPIC', 'layout', 'main']

ERROR_TOPIC = '/studio_script/tracking_error'
FILE_NAME = 'ffsm_layout.json'

ERROR_SCRIPT = '''// |EE - r| per tick: /ffsm/ee_pose (stamp = state time) against /leader/ground_truth (row t_s, x_m, y_m, ...)
import { Input } from "./types";

export const inputs = ["/ffsm/ee_pose", "/leader/ground_truth"];
export const output = "%(output)s";

type Output = { t_s: number; error_m: number; error_x_m: number; error_y_m: number };

const truth = new Map<number, [number, number]>(); // tick time [ms] -> reference (x, y) [m]

export default function script(
  event: Input<"/ffsm/ee_pose"> | Input<"/leader/ground_truth">,
): Output | undefined {
  if (event.topic === "/leader/ground_truth") {
    const d = (event.message as any).data;
    truth.set(Math.round(d[%(t)d] * 1000), [d[%(x)d], d[%(y)d]]);
    if (truth.size > 5000) {
      truth.delete(truth.keys().next().value as number);
    }
    return undefined;
  }
  const m = event.message as any;
  const t = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9;
  const ref = truth.get(Math.round(t * 1000));
  if (ref === undefined) {
    return undefined;
  }
  const ex = m.pose.position.x - ref[0];
  const ey = m.pose.position.y - ref[1];
  return { t_s: t, error_m: Math.hypot(ex, ey), error_x_m: ex, error_y_m: ey };
}
'''


def _path(value: str, label: str, **extra: Any) -> dict[str, Any]:
    return {'value': value, 'enabled': True, 'timestampMethod': 'receiveTime', 'label': label, **extra}


def layout(n_joints: int = 2) -> dict[str, Any]:
    """The layout as a dict (a Foxglove layout export: configById, userNodes, layout tree)."""
    from ffsm_interfaces.step_info import step_info_labels
    info = step_info_labels(n_joints)
    truth = list(T.GROUND_TRUTH_FIELDS)
    col = info.index
    topics3d = {t: {'visible': True} for t in (T.TOPIC_SIM_MARKERS, T.TOPIC_OBSTACLE_MARKERS, T.TOPIC_PREDICTED_PATH,
                                                T.TOPIC_LEADER_PREVIEW, T.TOPIC_LEADER_POSE, T.TOPIC_EE_POSE)}
    config = {
        '3D!ffsm_scene': {
            'followMode': 'follow-pose', 'followTf': 'world',
            'scene': {'transforms': {'showLabel': True, 'axisScale': 0.3}},
            'layers': {
                'grid': {'layerId': 'foxglove.Grid', 'visible': True, 'frameId': 'world', 'size': 6, 'divisions': 12,
                         'lineWidth': 1, 'color': '#248eff40', 'position': [0, 0, 0], 'rotation': [0, 0, 0]},
                'urdf': {'layerId': 'foxglove.Urdf', 'visible': True, 'sourceType': 'topic',
                         'topic': '/robot_description', 'label': 'FFSM (URDF)'},
            },
            'topics': topics3d,
            'cameraState': {'perspective': False, 'distance': 7, 'phi': 0, 'thetaOffset': 0,
                            'target': [0, 0, 0], 'targetOffset': [0, 0, 0], 'targetOrientation': [0, 0, 0, 1],
                            'fovy': 45, 'near': 0.01, 'far': 5000},
        },
        'Plot!tracking_error': {
            'title': 'tracking error |EE - r| [m]', 'showLegend': True, 'isSynced': True,
            'paths': [_path(f'{ERROR_TOPIC}.error_m', '|e| [m]'),
                      _path(f'{ERROR_TOPIC}.error_x_m', 'e_x [m]'),
                      _path(f'{ERROR_TOPIC}.error_y_m', 'e_y [m]')],
        },
        'Plot!clearance': {
            'title': 'min predicted clearance [m]', 'showLegend': True, 'isSynced': True,
            'paths': [_path(f'{T.TOPIC_STEP_INFO}.data[{col("min_pred_clearance_m")}]', 'min_pred_clearance_m'),
                      _path(f'{T.TOPIC_STEP_INFO}.data[{col("active_dampers")}]', 'active_dampers')],
        },
        'Plot!torques': {
            'title': 'commanded torques [N m]', 'showLegend': True, 'isSynced': True,
            'paths': [_path(f'{T.TOPIC_TORQUE_CMD}.effort[{i}]', f'tau_{i + 1} [N m]') for i in range(n_joints)],
        },
        'Plot!cf_state': {
            'title': 'CF: link up, lambda_cf, predictor', 'showLegend': True, 'isSynced': True,
            'paths': [_path(f'{T.TOPIC_LEADER_TRUTH}.data[{truth.index("link_up")}]', 'link_up'),
                      _path(f'{T.TOPIC_STEP_INFO}.data[{col("lambda_cf")}]', 'lambda_cf'),
                      _path(f'{T.TOPIC_STEP_INFO}.data[{col("predictor")}]', 'predictor code')],
        },
    }
    script = ERROR_SCRIPT % {'output': ERROR_TOPIC, 't': truth.index('t_s'), 'x': truth.index('x_m'),
                             'y': truth.index('y_m')}
    return {
        'configById': config,
        'globalVariables': {},
        'userNodes': {'ffsm_tracking_error': {'name': 'tracking error', 'sourceCode': script}},
        'playbackConfig': {'speed': 1},
        'layout': {
            'direction': 'row', 'splitPercentage': 55, 'first': '3D!ffsm_scene',
            'second': {'direction': 'column', 'splitPercentage': 50,
                       'first': {'direction': 'column', 'first': 'Plot!tracking_error', 'second': 'Plot!clearance'},
                       'second': {'direction': 'column', 'first': 'Plot!torques', 'second': 'Plot!cf_state'}},
        },
    }


def text() -> str:
    return json.dumps(layout(), indent=2, sort_keys=False) + '\n'


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='python -m ffsm_graph.foxglove_layout', description=__doc__.split('\n')[0])
    ap.add_argument('--check', action='store_true')
    a = ap.parse_args(argv)
    path = share.SOURCE_ROOT / share.FOLDERS['foxglove'] / FILE_NAME
    if a.check:
        ok = path.is_file() and path.read_text() == text()
        if not ok:
            print(f'stale: {path} (regenerate: python -m ffsm_graph.foxglove_layout)', file=sys.stderr)
        return 0 if ok else 1
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text())
    print(f'wrote {path}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
