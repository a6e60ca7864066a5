"""The networks' sizes and options (``Config``), and the tasks and joints in the order
the bundle lists them. Imported by the networks (``model.py``, ``vision.py``) and the trainer."""

from __future__ import annotations

from dataclasses import dataclass, field

TASKS = ["pick_place", "push_plate", "push_box", "close_pliers", "towel_rub"]
JOINTS = ["base", "shoulder", "elbow", "wrist", "wrist_rotate", "gripper"]


@dataclass(frozen=True)
class Config:
    image_size: int = 128
    latent_size: int = 256
    num_tasks: int = len(TASKS)
    num_joints: int = len(JOINTS)
    lstm_layers: int = 3
    lstm_cells: int = 100
    components: int = 50
    dropout: float = 0.5
    conv_channels: tuple = field(default=(16, 32, 64, 128))
    # The "pose" feature block: where the arm was commanded to be before this tick (every
    # joint, model units), the same for the tick's six steps. Not in the paper (its
    # controller sees only the picture); what LeRobot's policies call observation.state.
    pose_input: bool = False
    # With pose_input: the mixture means are offsets from the pose of the joint being
    # predicted (the graph adds it; the bundle contract is unchanged), so predicting "stay"
    # is the starting point and the network learns the motion.
    pose_residual: bool = False
    # With pose_input, how the LSTM sees the pose: (pose - pose_center) * pose_gain, so that
    # the arm's few hundred microseconds of travel (0.1 model units) weigh like the latent's
    # unit-scale values; the residual means still start from the raw pose. 0 and 1: as is.
    pose_center: float = 0.0
    pose_gain: float = 1.0
    # With pose_input: the LSTM also sees the last tick's motion, (pose - the previous tick's
    # pose) * motion_gain (50: 40 us of travel reads 1.0), which the graph computes from a
    # state tensor of its own ("motion": previous pose, motion, started); zero on the first
    # tick after a reset. The bundle's features are unchanged.
    motion_input: bool = False
    motion_gain: float = 50.0
    # The paper's autoregressive head: joint j's step sees joint j-1's sampled value (the
    # prev_joint block). False: the paper's "no autoregressive" ablation, every joint
    # predicted from one LSTM step per tick. The bundle keeps the per-joint call (the
    # runtime runs both the same way): the graph advances the LSTM at the tick's first
    # joint, holds its state for the others and picks joint j's mixture by the joint
    # one-hot; there is no prev_joint block.
    autoregressive: bool = True
    # The crop of the camera frame the training pictures were taken from (x0, y0, x1, y1
    # fractions; the dataset's image.crop): the bundle's manifest says it, so the runtime
    # crops the camera's frames the same way. Not part of the network's weights.
    crop: tuple = (0.0, 0.0, 1.0, 1.0)
    # Encoder options for where small objects are (not in the paper). coord_conv: the
    # first convolution also sees each pixel's x and y (-1..1; CoordConv, Liu et al. 2018),
    # constants inside the graph, so the bundle still takes the 3-channel picture.
    # keypoints K: a 1x1 convolution of the second stage's maps (a quarter of the picture's
    # side) to K maps, each a spatial softmax whose expected x, y (Finn et al. 2016, "deep
    # spatial autoencoders") ARE the latent's last 2K values (x then y per keypoint, -1..1):
    # the generator and the controller read the places themselves. (Read beside the
    # flattened maps instead, the keypoints were left unused: the softmax stayed flat.)
    coord_conv: bool = False
    keypoints: int = 0
    # Latent dimensions the runtime holds at their value on the task's first tick
    # (manifest encoder.latched, format 4): where the objects stood, read before the arm
    # moved (armpilot_train/places.py). Not part of the weights; a trainer feeding the
    # controller holds them the same way.
    latched: tuple = ()

    @property
    def feature_blocks(self) -> list:
        """The manifest's ``controller.features``, in order."""
        return (["latent", "task"] + (["pose"] if self.pose_input else [])
                + (["prev_joint"] if self.autoregressive else []) + ["joint_index"])

    @property
    def feature_size(self) -> int:
        # latent, task one-hot, [pose], previously sampled joint value, joint-index one-hot
        return (self.latent_size + self.num_tasks + (self.num_joints if self.pose_input else 0)
                + (1 if self.autoregressive else 0) + self.num_joints)

    @property
    def lstm_input_size(self) -> int:
        """What the first LSTM layer sees: the features (without the joint one-hot when
        not autoregressive: one step a tick), plus the motion block."""
        return (self.feature_size - (0 if self.autoregressive else self.num_joints)
                + (self.num_joints if self.motion_input else 0))

    @property
    def head_mixtures(self) -> int:
        """Mixtures the head predicts per LSTM step: 1, or every joint's (not autoregressive)."""
        return 1 if self.autoregressive else self.num_joints

    @property
    def motion_state_size(self) -> int:
        """The motion state: previous pose, motion (num_joints each) and a started flag."""
        return 2 * self.num_joints + 1

    @property
    def conv_out(self) -> int:
        """What the latent's linear heads read: the last stage's maps flattened."""
        side = self.image_size // (2 ** len(self.conv_channels))
        return self.conv_channels[-1] * side * side

    KEYPOINT_STAGE = 2  # the keypoints read the second stage's maps (32x32 of 128x128)
