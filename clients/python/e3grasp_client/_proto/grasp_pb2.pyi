from google.protobuf import struct_pb2 as _struct_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Encoding(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ENCODING_UNSPECIFIED: _ClassVar[Encoding]
    ENCODING_RAW: _ClassVar[Encoding]
    ENCODING_PNG: _ClassVar[Encoding]
    ENCODING_JPEG: _ClassVar[Encoding]

class DepthDtype(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    DEPTH_DTYPE_UNSPECIFIED: _ClassVar[DepthDtype]
    DEPTH_DTYPE_UINT16: _ClassVar[DepthDtype]
    DEPTH_DTYPE_FLOAT32: _ClassVar[DepthDtype]
ENCODING_UNSPECIFIED: Encoding
ENCODING_RAW: Encoding
ENCODING_PNG: Encoding
ENCODING_JPEG: Encoding
DEPTH_DTYPE_UNSPECIFIED: DepthDtype
DEPTH_DTYPE_UINT16: DepthDtype
DEPTH_DTYPE_FLOAT32: DepthDtype

class CameraIntrinsics(_message.Message):
    __slots__ = ("fx", "fy", "cx", "cy")
    FX_FIELD_NUMBER: _ClassVar[int]
    FY_FIELD_NUMBER: _ClassVar[int]
    CX_FIELD_NUMBER: _ClassVar[int]
    CY_FIELD_NUMBER: _ClassVar[int]
    fx: float
    fy: float
    cx: float
    cy: float
    def __init__(self, fx: _Optional[float] = ..., fy: _Optional[float] = ..., cx: _Optional[float] = ..., cy: _Optional[float] = ...) -> None: ...

class Mask(_message.Message):
    __slots__ = ("data", "encoding")
    DATA_FIELD_NUMBER: _ClassVar[int]
    ENCODING_FIELD_NUMBER: _ClassVar[int]
    data: bytes
    encoding: Encoding
    def __init__(self, data: _Optional[bytes] = ..., encoding: _Optional[_Union[Encoding, str]] = ...) -> None: ...

class DetectOptions(_message.Message):
    __slots__ = ("max_grasps", "min_score", "nms_distance", "nms_angle_deg", "min_width", "max_width", "collision_check", "roi", "extrinsics", "base_frame_id", "workspace_mask", "object_mask", "workspace", "workspace_box", "workspace_box_frame", "rank", "track")
    MAX_GRASPS_FIELD_NUMBER: _ClassVar[int]
    MIN_SCORE_FIELD_NUMBER: _ClassVar[int]
    NMS_DISTANCE_FIELD_NUMBER: _ClassVar[int]
    NMS_ANGLE_DEG_FIELD_NUMBER: _ClassVar[int]
    MIN_WIDTH_FIELD_NUMBER: _ClassVar[int]
    MAX_WIDTH_FIELD_NUMBER: _ClassVar[int]
    COLLISION_CHECK_FIELD_NUMBER: _ClassVar[int]
    ROI_FIELD_NUMBER: _ClassVar[int]
    EXTRINSICS_FIELD_NUMBER: _ClassVar[int]
    BASE_FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    WORKSPACE_MASK_FIELD_NUMBER: _ClassVar[int]
    OBJECT_MASK_FIELD_NUMBER: _ClassVar[int]
    WORKSPACE_FIELD_NUMBER: _ClassVar[int]
    WORKSPACE_BOX_FIELD_NUMBER: _ClassVar[int]
    WORKSPACE_BOX_FRAME_FIELD_NUMBER: _ClassVar[int]
    RANK_FIELD_NUMBER: _ClassVar[int]
    TRACK_FIELD_NUMBER: _ClassVar[int]
    max_grasps: int
    min_score: float
    nms_distance: float
    nms_angle_deg: float
    min_width: float
    max_width: float
    collision_check: bool
    roi: _containers.RepeatedScalarFieldContainer[float]
    extrinsics: _containers.RepeatedScalarFieldContainer[float]
    base_frame_id: str
    workspace_mask: Mask
    object_mask: Mask
    workspace: str
    workspace_box: _containers.RepeatedScalarFieldContainer[float]
    workspace_box_frame: str
    rank: str
    track: bool
    def __init__(self, max_grasps: _Optional[int] = ..., min_score: _Optional[float] = ..., nms_distance: _Optional[float] = ..., nms_angle_deg: _Optional[float] = ..., min_width: _Optional[float] = ..., max_width: _Optional[float] = ..., collision_check: _Optional[bool] = ..., roi: _Optional[_Iterable[float]] = ..., extrinsics: _Optional[_Iterable[float]] = ..., base_frame_id: _Optional[str] = ..., workspace_mask: _Optional[_Union[Mask, _Mapping]] = ..., object_mask: _Optional[_Union[Mask, _Mapping]] = ..., workspace: _Optional[str] = ..., workspace_box: _Optional[_Iterable[float]] = ..., workspace_box_frame: _Optional[str] = ..., rank: _Optional[str] = ..., track: _Optional[bool] = ...) -> None: ...

class DetectRequest(_message.Message):
    __slots__ = ("request_id", "rgb", "rgb_encoding", "depth", "depth_encoding", "depth_dtype", "height", "width", "depth_scale", "intrinsics", "options", "frame_id", "stamp", "rgb_shm", "depth_shm")
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    RGB_FIELD_NUMBER: _ClassVar[int]
    RGB_ENCODING_FIELD_NUMBER: _ClassVar[int]
    DEPTH_FIELD_NUMBER: _ClassVar[int]
    DEPTH_ENCODING_FIELD_NUMBER: _ClassVar[int]
    DEPTH_DTYPE_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    DEPTH_SCALE_FIELD_NUMBER: _ClassVar[int]
    INTRINSICS_FIELD_NUMBER: _ClassVar[int]
    OPTIONS_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    STAMP_FIELD_NUMBER: _ClassVar[int]
    RGB_SHM_FIELD_NUMBER: _ClassVar[int]
    DEPTH_SHM_FIELD_NUMBER: _ClassVar[int]
    request_id: str
    rgb: bytes
    rgb_encoding: Encoding
    depth: bytes
    depth_encoding: Encoding
    depth_dtype: DepthDtype
    height: int
    width: int
    depth_scale: float
    intrinsics: CameraIntrinsics
    options: DetectOptions
    frame_id: str
    stamp: float
    rgb_shm: SharedMemoryRef
    depth_shm: SharedMemoryRef
    def __init__(self, request_id: _Optional[str] = ..., rgb: _Optional[bytes] = ..., rgb_encoding: _Optional[_Union[Encoding, str]] = ..., depth: _Optional[bytes] = ..., depth_encoding: _Optional[_Union[Encoding, str]] = ..., depth_dtype: _Optional[_Union[DepthDtype, str]] = ..., height: _Optional[int] = ..., width: _Optional[int] = ..., depth_scale: _Optional[float] = ..., intrinsics: _Optional[_Union[CameraIntrinsics, _Mapping]] = ..., options: _Optional[_Union[DetectOptions, _Mapping]] = ..., frame_id: _Optional[str] = ..., stamp: _Optional[float] = ..., rgb_shm: _Optional[_Union[SharedMemoryRef, _Mapping]] = ..., depth_shm: _Optional[_Union[SharedMemoryRef, _Mapping]] = ...) -> None: ...

class SharedMemoryRef(_message.Message):
    __slots__ = ("region", "offset", "byte_size")
    REGION_FIELD_NUMBER: _ClassVar[int]
    OFFSET_FIELD_NUMBER: _ClassVar[int]
    BYTE_SIZE_FIELD_NUMBER: _ClassVar[int]
    region: str
    offset: int
    byte_size: int
    def __init__(self, region: _Optional[str] = ..., offset: _Optional[int] = ..., byte_size: _Optional[int] = ...) -> None: ...

class RegisterSharedMemoryRequest(_message.Message):
    __slots__ = ("name", "byte_size")
    NAME_FIELD_NUMBER: _ClassVar[int]
    BYTE_SIZE_FIELD_NUMBER: _ClassVar[int]
    name: str
    byte_size: int
    def __init__(self, name: _Optional[str] = ..., byte_size: _Optional[int] = ...) -> None: ...

class UnregisterSharedMemoryRequest(_message.Message):
    __slots__ = ("name",)
    NAME_FIELD_NUMBER: _ClassVar[int]
    name: str
    def __init__(self, name: _Optional[str] = ...) -> None: ...

class SharedMemoryStatusRequest(_message.Message):
    __slots__ = ("name",)
    NAME_FIELD_NUMBER: _ClassVar[int]
    name: str
    def __init__(self, name: _Optional[str] = ...) -> None: ...

class SharedMemoryRegion(_message.Message):
    __slots__ = ("name", "byte_size", "requests")
    NAME_FIELD_NUMBER: _ClassVar[int]
    BYTE_SIZE_FIELD_NUMBER: _ClassVar[int]
    REQUESTS_FIELD_NUMBER: _ClassVar[int]
    name: str
    byte_size: int
    requests: int
    def __init__(self, name: _Optional[str] = ..., byte_size: _Optional[int] = ..., requests: _Optional[int] = ...) -> None: ...

class SharedMemoryStatus(_message.Message):
    __slots__ = ("enabled", "regions")
    ENABLED_FIELD_NUMBER: _ClassVar[int]
    REGIONS_FIELD_NUMBER: _ClassVar[int]
    enabled: bool
    regions: _containers.RepeatedCompositeFieldContainer[SharedMemoryRegion]
    def __init__(self, enabled: _Optional[bool] = ..., regions: _Optional[_Iterable[_Union[SharedMemoryRegion, _Mapping]]] = ...) -> None: ...

class Vec3(_message.Message):
    __slots__ = ("x", "y", "z")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    z: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ...) -> None: ...

class Quaternion(_message.Message):
    __slots__ = ("x", "y", "z", "w")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    W_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    z: float
    w: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ..., w: _Optional[float] = ...) -> None: ...

class Grasp(_message.Message):
    __slots__ = ("score", "width", "height", "depth", "position", "orientation", "object_id", "track_id", "age")
    SCORE_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    DEPTH_FIELD_NUMBER: _ClassVar[int]
    POSITION_FIELD_NUMBER: _ClassVar[int]
    ORIENTATION_FIELD_NUMBER: _ClassVar[int]
    OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    TRACK_ID_FIELD_NUMBER: _ClassVar[int]
    AGE_FIELD_NUMBER: _ClassVar[int]
    score: float
    width: float
    height: float
    depth: float
    position: Vec3
    orientation: Quaternion
    object_id: int
    track_id: int
    age: int
    def __init__(self, score: _Optional[float] = ..., width: _Optional[float] = ..., height: _Optional[float] = ..., depth: _Optional[float] = ..., position: _Optional[_Union[Vec3, _Mapping]] = ..., orientation: _Optional[_Union[Quaternion, _Mapping]] = ..., object_id: _Optional[int] = ..., track_id: _Optional[int] = ..., age: _Optional[int] = ...) -> None: ...

class Error(_message.Message):
    __slots__ = ("code", "field", "message")
    CODE_FIELD_NUMBER: _ClassVar[int]
    FIELD_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    code: str
    field: str
    message: str
    def __init__(self, code: _Optional[str] = ..., field: _Optional[str] = ..., message: _Optional[str] = ...) -> None: ...

class DetectResponse(_message.Message):
    __slots__ = ("request_id", "model_id", "frame_id", "stamp", "grasps", "base_frame_id", "grasps_base", "timings_ms", "warnings", "applied_options", "dropped_request_ids", "error")
    class TimingsMsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    STAMP_FIELD_NUMBER: _ClassVar[int]
    GRASPS_FIELD_NUMBER: _ClassVar[int]
    BASE_FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    GRASPS_BASE_FIELD_NUMBER: _ClassVar[int]
    TIMINGS_MS_FIELD_NUMBER: _ClassVar[int]
    WARNINGS_FIELD_NUMBER: _ClassVar[int]
    APPLIED_OPTIONS_FIELD_NUMBER: _ClassVar[int]
    DROPPED_REQUEST_IDS_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    request_id: str
    model_id: str
    frame_id: str
    stamp: float
    grasps: _containers.RepeatedCompositeFieldContainer[Grasp]
    base_frame_id: str
    grasps_base: _containers.RepeatedCompositeFieldContainer[Grasp]
    timings_ms: _containers.ScalarMap[str, float]
    warnings: _containers.RepeatedScalarFieldContainer[str]
    applied_options: _struct_pb2.Struct
    dropped_request_ids: _containers.RepeatedScalarFieldContainer[str]
    error: Error
    def __init__(self, request_id: _Optional[str] = ..., model_id: _Optional[str] = ..., frame_id: _Optional[str] = ..., stamp: _Optional[float] = ..., grasps: _Optional[_Iterable[_Union[Grasp, _Mapping]]] = ..., base_frame_id: _Optional[str] = ..., grasps_base: _Optional[_Iterable[_Union[Grasp, _Mapping]]] = ..., timings_ms: _Optional[_Mapping[str, float]] = ..., warnings: _Optional[_Iterable[str]] = ..., applied_options: _Optional[_Union[_struct_pb2.Struct, _Mapping]] = ..., dropped_request_ids: _Optional[_Iterable[str]] = ..., error: _Optional[_Union[Error, _Mapping]] = ...) -> None: ...

class GetModelInfoRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ModelInfo(_message.Message):
    __slots__ = ("model_id", "variant", "input_width", "input_height", "max_batch_size", "max_request_bytes", "info")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    VARIANT_FIELD_NUMBER: _ClassVar[int]
    INPUT_WIDTH_FIELD_NUMBER: _ClassVar[int]
    INPUT_HEIGHT_FIELD_NUMBER: _ClassVar[int]
    MAX_BATCH_SIZE_FIELD_NUMBER: _ClassVar[int]
    MAX_REQUEST_BYTES_FIELD_NUMBER: _ClassVar[int]
    INFO_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    variant: str
    input_width: int
    input_height: int
    max_batch_size: int
    max_request_bytes: int
    info: _struct_pb2.Struct
    def __init__(self, model_id: _Optional[str] = ..., variant: _Optional[str] = ..., input_width: _Optional[int] = ..., input_height: _Optional[int] = ..., max_batch_size: _Optional[int] = ..., max_request_bytes: _Optional[int] = ..., info: _Optional[_Union[_struct_pb2.Struct, _Mapping]] = ...) -> None: ...
