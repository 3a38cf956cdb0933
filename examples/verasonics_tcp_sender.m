% verasonics_tcp_sender.m: stream B-mode frames to freehand_us_guide's tcp_stream node, as the
% thesis's system did (each 2-D frame flattened to 1-D and sent over Ethernet in pieces).
%
% Register sendBmodeFrame as an external processing function of your Verasonics script
% (Process structure, classname 'External', method 'sendBmodeFrame', srcData the image buffer)
% after opening the connection once:
%
%   global fugSocket fugFrame
%   fugSocket = tcpclient('192.168.1.20', 18950);   % the ROS computer, tcp_stream's ~port
%   fugFrame = 0;
%
% Header, 32 bytes, little-endian (src/freehand_us_guide/io/tcp_frames.py):
%   'FUSF' | uint16 version 1 | uint16 pixel type (1 uint8) | uint32 rows | uint32 columns |
%   uint32 frame number | single spacing_u (m) | single spacing_v (m) | uint32 payload bytes
% then the pixels row by row (row 1 nearest the transducer): MATLAB is column-major, so the
% frame is transposed before it is flattened.
function sendBmodeFrame(img)
    global fugSocket fugFrame
    spacing = [1.5e-4, 1.5e-4];                    % m per column, m per row: your scan conversion
    img = uint8(min(max(round(double(img)), 0), 255));
    [rows, columns] = size(img);
    payload = reshape(img.', [], 1);               % row by row
    header = [uint8('FUSF'), le(uint16(1)), le(uint16(1)), le(uint32(rows)), le(uint32(columns)), ...
              le(uint32(fugFrame)), le(single(spacing(1))), le(single(spacing(2))), le(uint32(numel(payload)))];
    write(fugSocket, header);
    piece = 65536;                                 % send in pieces, as the thesis did
    for start = 1:piece:numel(payload)
        write(fugSocket, payload(start:min(start + piece - 1, end)).');
    end
    fugFrame = fugFrame + 1;
end

function bytes = le(value)
    % little-endian bytes of a numeric scalar
    bytes = typecast(value, 'uint8');
    [~, ~, endian] = computer;
    if endian == 'B'
        bytes = fliplr(bytes);
    end
end
